"""The approach on the calibrated model: the arm pose at hover and the hover point from the
calibrated (physical) model's tip, not constant curvature's.

On the real arm the straight section at tilt 90° sags (on the shipped simulated arm its tip hangs
~145 mm lower and ~60 mm shorter than constant curvature puts it, its tangent ~50° below the
horizontal), so a hover planned on constant curvature (:func:`.approach.plan_hover`) puts the
real tip far from the target. On a calibrated profile (``TipSolver.physical`` set)
:func:`plan_calibrated_hover`:

1. keeps the constant-curvature plan's yaw (facing the direction ``d``), tilt (the upper end of
   the range) and extension (the lower end: the whole telescope is left for the insertion);
2. chooses the bend (κ cos φ, κ sin φ) whose calibrated-model tip tangent points along ``d``
   (Levenberg–Marquardt on the two components of the tangent across ``d``, started from the best
   of a coarse grid of bends — near straight every cable is slack and the tangent does not move —
   with a small pull towards the least bend, since slack cables leave a family of bends that line
   it up), within ``limits.max_curvature_per_m``; the statics are warm-started from the straight
   arm's (a cold bent solve ramps the load and costs ~100× more on a sagging arm);
3. keeps the insertion possible: the calibrated model's line of ``standoff + depth`` along ``d``
   from that pose (:func:`~tiltx_mission.kinematics.insertion.plan_insertion`, the planner the
   controller runs) must be followable within the limits. A sagging arm holds its tip up on the
   line by bending more as the telescope extends, so a pose that already spends the bend on the
   tangent cannot follow it; then the bend is scaled back (bisection on the fraction of the
   aligning bend) to the largest the line still follows, and :attr:`HoverPlan.bend_note` says
   so with the tangent's angle from ``d``;
4. puts the hover point where the calibrated model's tip at that pose is ``standoff`` short of
   the target along ``d``; the extension after the insertion is the line's last knot, so the
   "extension to spare" and the wall clearance are the calibrated model's.

When the calibrated model cannot plan it (no bend, not even straight, from which the line can
be followed; statics that do not converge) the constant-curvature plan is returned with the
reason (:attr:`HoverPlan.reason`), logged by the caller: the fallback.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.kinematics import FRD_FROM_U, ArmModel
from tiltx_mission.kinematics.insertion import KNOT_SPACING_M, InsertionLine, plan_insertion
from tiltx_mission.kinematics.tip import TipSolver
from tiltx_mission.mission.approach import HoverPlan, plan_hover, yaw_rotation
from tiltx_mission.mission.schema import Target
from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]
TANGENT_TOLERANCE_RAD = 1e-4
"""The alignment solve stops when the tip tangent is this close to the direction."""
LEAST_BEND_WEIGHT = 1e-4
"""rad per 1/m: the alignment's pull towards the least bend (it costs ~(w κ)² of alignment)"""
NOTE_ANGLE_RAD = math.radians(1.0)
"""A tangent further than this from the direction at hover is reported (``bend_note``)."""
BISECTION_STEPS = 6
"""Halvings of the bend fraction when the aligning bend leaves the line unfollowable (1/64)."""
SEARCH_SPACING_M = 5e-3
"""Knot spacing of the lines tried during the search (the chosen pose's line is planned at the
default spacing, as the controller does)."""


def direction_u(target: Target) -> tuple[F64, float]:
    """(the target's horizontal direction in {U} of the vehicle facing it, the yaw)."""
    d = np.asarray(target.direction_ned, dtype=float)
    d[2] = 0.0
    d /= np.linalg.norm(d)
    yaw = math.atan2(d[1], d[0])
    d_u = FRD_FROM_U @ (yaw_rotation(yaw).T @ d)
    out: F64 = d_u / np.linalg.norm(d_u)
    return out, yaw


class _Frames:
    """Tip positions and tangents of configurations on the calibrated model (warm-started)."""

    def __init__(self, solver: TipSolver, tilt_rad: float, extension_m: float) -> None:
        assert solver.physical is not None
        self.solver = solver
        self.arm = solver.physical
        self._guess: F64 | None = None
        self.solves = 0
        # the straight arm first: its statics converge cold at once, and a bent arm's do from it
        # (a cold bent solve ramps the load and costs ~100× more on a sagging arm)
        self(np.array([[tilt_rad, extension_m, 0.0, 0.0]]))
        assert self._guess is not None
        self.straight: F64 = self._guess.copy()

    def __call__(self, configs: F64) -> tuple[F64, F64]:
        c = np.atleast_2d(np.asarray(configs, dtype=float))
        q = self.solver.model.config_to_motors(c[:, 0], c[:, 1], c[:, 2], c[:, 3]).reshape(-1, 5)
        guess = None if self._guess is None else np.repeat(self._guess[None], len(q), axis=0)
        st = self.arm.solve(q, guess=guess)
        self.solves += 1
        if guess is not None and not st.converged.all():
            st = self.arm.solve(q)  # cold, with the load ramp
            self.solves += 1
        if not st.converged.all():
            raise RuntimeError("the calibrated model's statics do not converge near the hover pose")
        self._guess = st.curvature.reshape(len(q), -1, self.arm.components)[0].copy()
        tangents = st.disc_r_u[:, :, 2]
        return st.tip_u.copy(), tangents / np.linalg.norm(tangents, axis=-1, keepdims=True)


def _angle(t: F64, d: F64) -> F64:
    """Angles (...) between unit vectors t (..., 3) and d (3,)."""
    out: F64 = np.arctan2(np.linalg.norm(np.cross(t, d), axis=-1), t @ d)
    return out


def align_tangent(
    solver: TipSolver,
    tilt_rad: float,
    extension_m: float,
    d_u: F64,
    *,
    max_iterations: int = 20,
    frames: _Frames | None = None,
) -> tuple[F64, float]:
    """The bend x = (κ cos φ, κ sin φ), |κ| ≤ max, whose calibrated-model tip tangent at
    (tilt, extension) is nearest ``d_u``; returns (x, angle left)."""
    kmax = solver.profile.limits.max_curvature_per_m
    frames = frames or _Frames(solver, tilt_rad, extension_m)

    def cfg(x: F64) -> F64:
        x2 = np.atleast_2d(x)
        return np.stack(
            [np.full(len(x2), tilt_rad), np.full(len(x2), extension_m), np.hypot(x2[:, 0], x2[:, 1]),
             np.arctan2(x2[:, 1], x2[:, 0])], axis=-1)  # fmt: skip

    def project(x: F64) -> F64:
        k = float(np.hypot(x[0], x[1]))
        return x * (kmax / k) if k > kmax else x

    # two unit vectors across d: the residual is the tangent's components along them
    a = np.cross(d_u, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-9:
        a = np.cross(d_u, [1.0, 0.0, 0.0])
    e1 = a / np.linalg.norm(a)
    e2 = np.cross(d_u, e1)
    across = np.stack([e1, e2])

    # start: the best of the straight arm and rings of bends (one batch)
    ks = np.array([1 / 3, 2 / 3, 1.0]) * kmax
    ph = np.radians(np.arange(0, 360, 45))
    grid = np.concatenate([np.zeros((1, 2)), np.stack([np.outer(ks, np.cos(ph)).ravel(),
                                                       np.outer(ks, np.sin(ph)).ravel()], axis=-1)])  # fmt: skip
    _, tg = frames(cfg(grid))
    angles = _angle(tg, d_u)
    x = grid[int(np.argmin(angles))].copy()
    err = float(angles.min())
    eps = 2e-3
    lam = 1e-3
    for _ in range(max_iterations):
        pts = np.stack([x, x + np.array([eps, 0.0]), x + np.array([0.0, eps])])
        _, t = frames(cfg(pts))
        # the tangent across d, and a small pull towards the least bend (where slack cables leave
        # a family of bends that line the tangent up, the least of them)
        r = np.concatenate([across @ t[0], LEAST_BEND_WEIGHT * x])
        jac = np.concatenate([(across @ (t[1:] - t[0]).T) / eps, LEAST_BEND_WEIGHT * np.eye(2)])
        accepted = False
        for _ in range(8):
            a2 = jac.T @ jac
            step = np.linalg.solve(a2 + lam * np.diag(np.diag(a2) + 1e-12), -jac.T @ r)
            xt = project(x + step)
            _, tt = frames(cfg(xt))
            et = float(_angle(tt[0], d_u))
            if et**2 + float(LEAST_BEND_WEIGHT**2 * (xt @ xt)) < err**2 + float(LEAST_BEND_WEIGHT**2 * (x @ x)):
                x, err, accepted = xt, et, True
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 10.0
        if not accepted:
            break
    return x, err


def plan_calibrated_hover(
    target: Target, profile: HardwareProfile, solver: TipSolver, model: ArmModel | None = None
) -> HoverPlan:
    """The hover plan on the calibrated model (see the module doc), or the constant-curvature
    plan with :attr:`HoverPlan.reason` when that model cannot plan it."""
    cc = plan_hover(target, profile, model)
    if solver.physical is None:
        return replace(cc, reason="the profile has no calibrated model")
    try:
        return _plan(target, profile, solver, cc)
    except (np.linalg.LinAlgError, FloatingPointError, ValueError, RuntimeError) as exc:
        return replace(cc, reason=f"the calibrated model failed ({type(exc).__name__}: {exc})")


def _plan(target: Target, profile: HardwareProfile, solver: TipSolver, cc: HoverPlan) -> HoverPlan:
    d_u, yaw = direction_u(target)
    tilt, ext0 = cc.tilt_rad, cc.extension_at_hover_m
    dist = cc.insert_distance_m
    kmax = profile.limits.max_curvature_per_m
    frames = _Frames(solver, tilt, ext0)
    x_aligned, aligned_err = align_tangent(solver, tilt, ext0, d_u, frames=frames)

    def pose(f: float) -> tuple[float, float, float, float]:
        x = f * x_aligned
        k = float(np.hypot(x[0], x[1]))
        return (tilt, ext0, k, float(math.atan2(x[1], x[0])) if k > 0 else 0.0)

    def line(f: float, spacing: float = SEARCH_SPACING_M) -> InsertionLine:
        return plan_insertion(solver, pose(f), dist, d_u, spacing_m=spacing, start_guess=frames.straight)

    first = line(1.0)
    f = 1.0
    blocked = not first.ok
    if blocked:
        lo, hi = 0.0, 1.0
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if line(mid).ok:
                lo = mid
            else:
                hi = mid
        f = lo
        if f == 0.0 and not (straight := line(0.0)).ok:
            return replace(
                cc,
                reason=f"the calibrated model's insertion of {dist * 1e3:.0f} mm along the target's direction "
                f"cannot be followed from any bend at hover, not even straight: {straight.reason}",
            )
    final = line(f, KNOT_SPACING_M)
    step = 1.0 / 2**BISECTION_STEPS
    while not final.ok and f > 0.0:  # the finer line did not follow where the coarse one did
        f = max(0.0, f - step)
        final = line(f, KNOT_SPACING_M)
    if not final.ok:
        return replace(cc, reason=f"the calibrated model's insertion from the hover pose: {final.reason}")
    config = pose(f)
    tip_u, tangent = frames(np.array([config]))
    tip_u, tangent = tip_u[0], tangent[0]
    err = float(_angle(tangent, d_u))
    note = None
    if err > NOTE_ANGLE_RAD:
        up = np.cross(d_u, np.cross([0.0, 0.0, 1.0], d_u))  # the vertical across d
        below = -math.degrees(math.atan2(float(tangent @ up), float(tangent @ d_u))) if np.linalg.norm(up) else 0.0
        best = f"kappa {float(np.hypot(*x_aligned)):.2f} 1/m"
        if aligned_err > NOTE_ANGLE_RAD:
            best += f", still {math.degrees(aligned_err):.1f} deg off within the limit of {kmax:g} 1/m"
        why = (
            f"the bend that lines it up best ({best}) would leave the sagging arm too little curvature to hold "
            f"its tip on the {dist * 1e3:.0f} mm insertion line, so the bend at hover is {config[2]:.2f} 1/m, the "
            "most from which the line is followed"
            if blocked
            else f"the bend that lines it up best is at the limit ({best})"
        )
        note = (
            f"the calibrated model's tip tangent at hover is {math.degrees(err):.1f} deg off the target's direction "
            f"({below:.1f} deg below it): {why}"
        )
    p = np.asarray(target.point_ned_m, dtype=float)
    d_ned = yaw_rotation(yaw) @ (FRD_FROM_U @ d_u)
    standoff = target.standoff_mm / 1000.0
    tip_at_hover = p - d_ned * standoff
    hover = tip_at_hover - yaw_rotation(yaw) @ (FRD_FROM_U @ tip_u)
    ext_after = float(final.goal[1])
    clearance = float((p - hover) @ d_ned) - profile.airframe.propeller_forward_extent_m
    return replace(
        cc,
        position_ned_m=(float(hover[0]), float(hover[1]), float(hover[2])),
        extension_after_insert_m=ext_after,
        extension_spare_m=profile.geometry.extension_range_m[1] - ext_after,
        clearance_m=clearance,
        tip_at_hover_ned_m=(float(tip_at_hover[0]), float(tip_at_hover[1]), float(tip_at_hover[2])),
        kappa_per_m=config[2],
        phi_rad=config[3],
        model="physical",
        reason=None,
        tip_at_hover_u_m=(float(tip_u[0]), float(tip_u[1]), float(tip_u[2])),
        tangent_error_rad=err,
        bend_note=note,
    )


__all__ = ["align_tangent", "direction_u", "plan_calibrated_hover"]
