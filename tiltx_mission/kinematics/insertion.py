"""Insertions along the calibrated model: the tip on a straight line in {U}, the physical tip.

An insertion moves the tip ``distance`` along a straight line at constant tilt. With constant
curvature (:func:`tiltx_mission.manipulator.insertion.cartesian_line`) the line starts at the model's tip,
runs along the model's tip tangent, and each tick is a closed-form IK solution; on the real arm
(sag, friction, tolerances) the tip then follows another curve. When the profile holds a
calibrated physical model, :func:`plan_insertion` gives the line of the **physical** tip:

* start point: the calibrated model's tip for the commanded start configuration; direction: the
  model's tip tangent there (the way the real tip points), or the one asked;
* knots every ``spacing_m`` (at most 1 mm, at least 20 intervals) along it, each the
  configuration (tilt fixed; extension, κ cos φ, κ sin φ free) whose calibrated-model tip is on
  the line within ``tolerance_m``: continuation from knot to knot, the statics warm-started from
  the previous knot, Broyden updates of the 3×3 tip Jacobian (scaled to tip metres, damped: near
  straight a slack cable makes a bend direction dead) and a fresh finite-difference Jacobian when
  a step does not converge;
* every knot checked against the limits (tendon travel included).

It fails, with the reason, when the model's tip cannot follow the line (beyond its reach at this
tilt, a limit) or its statics do not converge: the controller then takes the constant-curvature
line (the oracle and fallback) and logs why. Between knots the path interpolates the
configuration linearly (φ continuous; at a straight knot φ is the neighbour's, which does not
move a motor); the tip then stays on the line to second order in the knot spacing (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tiltx_mission.kinematics.tip import TIP_TOLERANCE_M, Config, TipSolver

F64 = NDArray[np.float64]
KNOT_SPACING_M = 1e-3
"""At most this far between two knots of a calibrated insertion line."""
MIN_KNOTS = 20
MAX_KNOTS = 400
STRAIGHT_KAPPA = 1e-9


@dataclass
class InsertionLine:
    """A planned insertion. ``configs`` (n+1, 4): the knots at s = k/n (the first motor-equal to
    the start), ``tips_u`` their model tips; ``reason`` is None when the calibrated model follows
    the line, else why not (the caller falls back to constant curvature)."""

    start_point_u: F64
    end_point_u: F64
    direction_u: F64
    distance_m: float
    configs: F64
    tips_u: F64
    start_tangent_u: F64
    """the model's tip tangent at the start (the default direction)"""
    reason: str | None = None
    kappa_scale_m2: float = 0.02
    """L²/2: a curvature change of 1/m moves the tip about this many metres (for distances)"""
    evaluations: int = 0
    """statics solves (batched ones count once)"""

    @property
    def ok(self) -> bool:
        return self.reason is None

    @property
    def goal(self) -> F64:
        out: F64 = self.configs[-1].copy()
        return out

    def at(self, s: ArrayLike) -> F64:
        """Configurations (..., 4) at progress s in [0, 1]: linear between the knots."""
        sa = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        grid = np.linspace(0.0, 1.0, len(self.configs))
        out: F64 = np.stack([np.interp(sa, grid, self.configs[:, i]) for i in range(4)], axis=-1)
        return out

    def progress_of(self, q: ArrayLike) -> tuple[float, float]:
        """(s, distance) of the point of the knot polyline nearest configuration ``q`` (4,), in
        scaled coordinates (extension m; κ·L²/2 m of tip; tilt as the section length's arc)."""
        c = self.configs
        qa = np.asarray(q, dtype=float).reshape(4)
        w = np.array([1.0, 1.0, self.kappa_scale_m2, self.kappa_scale_m2])

        def xs(v: F64) -> F64:
            return (
                np.stack([v[..., 0], v[..., 1], v[..., 2] * np.cos(v[..., 3]), v[..., 2] * np.sin(v[..., 3])], axis=-1)
                * w
            )

        k = xs(c)
        x = xs(qa)
        a, b = k[:-1], k[1:]
        ab = b - a
        den = np.maximum((ab * ab).sum(-1), 1e-300)
        t = np.clip(((x - a) * ab).sum(-1) / den, 0.0, 1.0)
        d = np.linalg.norm(a + t[:, None] * ab - x, axis=-1)
        i = int(np.argmin(d))
        return (i + float(t[i])) / (len(c) - 1), float(d[i])


def knot_count(distance_m: float, spacing_m: float = KNOT_SPACING_M) -> int:
    return int(min(MAX_KNOTS, max(MIN_KNOTS, math.ceil(abs(distance_m) / spacing_m))))


def _to_x(c: Config | F64) -> F64:
    return np.array([c[1], c[2] * math.cos(c[3]), c[2] * math.sin(c[3])])


def knots_to_configs(tilt: float, xs: F64, phi_ref: float) -> F64:
    """Knots x = (extension, κ cos φ, κ sin φ) (n, 3) → configurations (n, 4), κ ≥ 0, φ continuous
    from ``phi_ref``; a straight knot takes the φ of its nearest bent neighbour (no motor moves)."""
    n = len(xs)
    kappa = np.hypot(xs[:, 1], xs[:, 2])
    bent = kappa > STRAIGHT_KAPPA
    phi = np.full(n, float(phi_ref))
    if bent.any():
        raw = np.arctan2(xs[:, 2], xs[:, 1])
        idx = np.flatnonzero(bent)
        # nearest bent knot for every knot (straight ones copy it)
        near = idx[np.clip(np.searchsorted(idx, np.arange(n)), 0, len(idx) - 1)]
        prev = idx[np.clip(np.searchsorted(idx, np.arange(n), side="right") - 1, 0, len(idx) - 1)]
        use = np.where(np.abs(prev - np.arange(n)) <= np.abs(near - np.arange(n)), prev, near)
        raw = raw[use]
        ref = float(phi_ref)
        for i in range(n):
            raw[i] = ref + (raw[i] - ref + math.pi) % (2 * math.pi) - math.pi
            ref = raw[i]
        phi = raw
    out: F64 = np.stack([np.full(n, tilt), xs[:, 0], kappa, phi], axis=-1)
    return out


def plan_insertion(
    solver: TipSolver,
    start: Config | ArrayLike,
    distance_m: float,
    direction_u: ArrayLike | None = None,
    *,
    spacing_m: float = KNOT_SPACING_M,
    tolerance_m: float = TIP_TOLERANCE_M,
    max_corrections: int = 6,
    start_guess: ArrayLike | None = None,
) -> InsertionLine:
    """The insertion line of the calibrated model from configuration ``start`` (see the module
    doc). ``solver.physical`` must be set (a calibrated profile, or ``use_physical=True``). A
    numerical failure of the model is a reason too (the caller falls back), not an exception.
    ``start_guess``: section curvatures (N, components) to start the start's statics from (a
    solution nearby; without, or when it does not converge there, a cold solve with the load
    ramp, which on a sagging arm costs ~100× more)."""
    try:
        return _plan(solver, start, distance_m, direction_u, spacing_m, tolerance_m, max_corrections, start_guess)
    except (np.linalg.LinAlgError, FloatingPointError, ValueError, RuntimeError) as exc:
        s0 = np.asarray(start, dtype=float).reshape(4)
        nan3 = np.full(3, np.nan)
        return InsertionLine(nan3, nan3, nan3, float(distance_m), s0[None].copy(), nan3[None].copy(), nan3,
                             reason=f"the calibrated model failed ({type(exc).__name__}: {exc})")  # fmt: skip


def _plan(
    solver: TipSolver,
    start: Config | ArrayLike,
    distance_m: float,
    direction_u: ArrayLike | None,
    spacing_m: float,
    tolerance_m: float,
    max_corrections: int,
    start_guess: ArrayLike | None = None,
) -> InsertionLine:
    assert solver.physical is not None, "plan_insertion needs the physical model"
    s0 = np.asarray(start, dtype=float).reshape(4)
    tilt = float(s0[0])
    geo = solver.profile.geometry
    lo_e, hi_e = geo.extension_range_m
    kmax = solver.profile.limits.max_curvature_per_m
    scale = np.array([1.0, 0.5 * geo.section_length_m**2, 0.5 * geo.section_length_m**2])
    eps = np.array([1e-5, 2e-3, 2e-3])
    evals = 0

    def cfgs(x: F64) -> F64:
        x2 = np.atleast_2d(x)
        return np.stack(
            [np.full(len(x2), tilt), x2[:, 0], np.hypot(x2[:, 1], x2[:, 2]), np.arctan2(x2[:, 2], x2[:, 1])], axis=-1
        )

    def tips(x: F64) -> F64:
        nonlocal evals
        evals += 1
        return solver.physical_tip(cfgs(x))

    def project(x: F64) -> F64:
        x = x.copy()
        x[0] = min(max(x[0], lo_e), hi_e)
        k = math.hypot(x[1], x[2])
        if k > kmax:
            x[1:] *= kmax / k
        return x

    def jacobian(x: F64) -> tuple[F64, F64]:
        t = tips(np.concatenate([x[None], x[None] + np.diag(eps)]))
        return t[0], ((t[1:] - t[0]) / eps[:, None]).T / scale  # (3, 3) per scaled variable

    def step(jac: F64, r: F64) -> F64:
        a = jac.T @ jac
        lam = 1e-6 * float(np.trace(a)) + 1e-18
        out: F64 = np.linalg.solve(a + lam * np.eye(3), jac.T @ r) / scale
        return out

    # the start: the model's tip and tangent (a cold solve: the load ramp if it needs one)
    solver._guess = None
    q0 = solver.model.config_to_motors(*s0)[None]
    st = None
    if start_guess is not None:
        g0 = np.asarray(start_guess, dtype=float).reshape(1, -1, solver.physical.components)
        st = solver.physical.solve(q0, guess=g0)
        evals += 1
        if not bool(st.converged[0]):
            st = None
    if st is None:
        st = solver.physical.solve(q0)
        evals += 1
    p0 = st.tip_u[0].copy()
    tangent = st.disc_r_u[0][:, 2].copy()
    d = tangent if direction_u is None else np.asarray(direction_u, dtype=float).reshape(3)
    nd = float(np.linalg.norm(d))
    d = d / nd if nd > 0 else d
    p1 = p0 + distance_m * d
    n = knot_count(distance_m, spacing_m)
    pts = p0[None] + np.linspace(0.0, 1.0, n + 1)[:, None] * (p1 - p0)[None]
    line = InsertionLine(p0, p1, d, float(distance_m), np.repeat(s0[None], n + 1, 0), np.repeat(p0[None], n + 1, 0),
                         tangent, kappa_scale_m2=float(scale[1]))  # fmt: skip
    if not bool(st.converged[0]):
        line.reason = "the calibrated model's statics do not converge at the start configuration"
        line.evaluations = evals
        return line
    solver._guess = st.curvature.reshape(1, -1, solver.physical.components)[0].copy()
    x = _to_x(s0)
    tip, jac = jacobian(x)
    tip = p0  # the knot 0 is the start itself
    xs = [x]
    knot_tips = [p0]
    for k in range(1, n + 1):
        target = pts[k]
        r = target - tip
        err = float(np.linalg.norm(r))
        fresh = False
        for it in range(max_corrections):
            dx = step(jac, r)
            xn = project(x + dx)
            tn = tips(xn[None])[0]
            rn = target - tn
            en = float(np.linalg.norm(rn))
            moved = (xn - x) * scale
            if float(moved @ moved) > 0:  # Broyden: what the step did to the tip
                jac = jac + np.outer((tn - tip) - jac @ moved, moved) / float(moved @ moved)
            if en < err or it == 0:
                x, tip, r, err = xn, tn, rn, en
            if err <= tolerance_m:
                break
            if not fresh and it >= 1:  # slow: a fresh Jacobian where the arm is now
                _, jac = jacobian(x)
                fresh = True
        if err > tolerance_m:
            done = (k - 1) / n * distance_m
            pt = ", ".join(f"{v * 1e3:.1f}" for v in target)
            line.reason = (
                f"the calibrated model's tip cannot follow the line beyond {done * 1e3:.1f} of {distance_m * 1e3:.1f} mm "
                f"(at ({pt}) mm in {{U}} it stays {err * 1e3:.2f} mm off: outside its reach at tilt "
                f"{math.degrees(tilt):.1f} deg within the extension and curvature limits)"
            )
            line.evaluations = evals
            return line
        xs.append(x)
        knot_tips.append(tip)
    configs = knots_to_configs(tilt, np.array(xs), float(s0[3]))
    if abs(s0[2]) > STRAIGHT_KAPPA:
        configs[0] = s0  # exactly the start (a straight start keeps the φ of the first bend)
    line.configs = configs
    line.tips_u = np.array(knot_tips)
    line.evaluations = evals
    bad = solver.model.limit_violations(configs[:, 0], configs[:, 1], configs[:, 2], configs[:, 3])
    if bad:
        line.reason = "the calibrated model's line leaves the limits: " + bad[0]
    return line


def tip_frame_u(solver: TipSolver, config: ArrayLike) -> tuple[F64, F64]:
    """(tip position, tip tangent) in {U} of one configuration on the solver's model (the
    calibrated physical one when it has it, else constant curvature)."""
    c = np.asarray(config, dtype=float).reshape(4)
    if solver.physical is None:
        t = np.asarray(solver.model.fk(*c), dtype=float)
        return t[:3, 3].copy(), t[:3, 2].copy()
    st = solver.physical.solve(solver.model.config_to_motors(*c)[None])
    return st.tip_u[0].copy(), st.disc_r_u[0][:, 2].copy()


__all__ = ["KNOT_SPACING_M", "InsertionLine", "knot_count", "knots_to_configs", "plan_insertion", "tip_frame_u"]
