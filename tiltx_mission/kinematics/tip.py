"""A model that lands the tip: inverse kinematics on the calibrated physical arm.

The constant-curvature IK (:meth:`ArmModel.ik`) gives the configuration whose *model* tip is at the
target; on the real arm (stiffness against weight, friction, tolerances) the tip then lands tens
to hundreds of millimetres away. When the profile holds a calibrated physical model (a profile
written by ``tiltx-mission calibrate``, recognised by :data:`CALIBRATED_MARKER` in its
``description``), :class:`TipSolver` finds the configuration (tilt, extension, κ, φ — what the
controller commands, through the profile's constant-curvature actuator map) whose **physical**
tip is at the target:

1. constant-curvature IK for a start (the policy of :mod:`.inverse`: least bending, or the tilt
   given), which stays the oracle and the fallback;
2. Newton on the physical model's tip over (tilt, extension, κ cos φ, κ sin φ) — the curvature
   vector has no singularity at straight — with the tilt fixed when given (3 equations, 3
   unknowns) or free (minimum-norm steps in variables scaled to tip metres, so the solution stays
   near the constant-curvature one); forward-difference Jacobian from one batched, warm-started
   statics solve per iteration; backtracking on the tip error; bounds projected (tilt and
   extension ranges, |κ| ≤ max);
3. accepted when the physical tip is within ``tolerance_m`` of the target and the configuration
   is within every limit (tendon travel included); otherwise the constant-curvature solution
   with the reason (:attr:`TipSolution.reason`), logged by the caller.

:class:`TipCorrector` is the closed-loop correction with live motion capture: after each move,
the measured tip's error is added to the point the IK aims at, bounded (default 5 iterations,
2 mm); see :mod:`tiltx_mission.mocap.tip_correction` for the executor's side.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tiltx_mission.kinematics.inverse import IK_TOLERANCE_M
from tiltx_mission.kinematics.model import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]
CALIBRATED_MARKER = "(calibrated by tiltx-mission calibrate)"
"""Added to the ``description`` of a profile written by ``tiltx-mission calibrate`` (for people;
the program reads the profile's ``calibrated`` field)."""
TIP_TOLERANCE_M = 1e-4
"""Newton's acceptance on the physical model's tip (0.1 mm; the model's own accuracy is ~0.3 mm)."""
Config = tuple[float, float, float, float]


def is_calibrated(profile: HardwareProfile) -> bool:
    """True for a profile written by ``tiltx-mission calibrate`` (its physical model is the arm's)."""
    return profile.calibrated


@dataclass
class TipSolution:
    """One tip target solved. ``config`` (tilt, extension, κ ≥ 0, φ) is what to command."""

    config: Config
    model: str
    """``physical`` (the calibrated model lands it) or ``constant_curvature`` (oracle / fallback)"""
    error_m: float
    """target − the chosen model's tip (physical when ``model == "physical"``)"""
    cc_config: Config
    cc_physical_error_m: float | None = None
    """where the constant-curvature solution's tip would land on the physical model (miss, m)"""
    iterations: int = 0
    reason: str | None = None
    """why the physical model was not used (not calibrated, did not converge, a limit)"""
    tip_u: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """the chosen model's tip"""


@dataclass
class TipSolver:
    """IK that uses the profile's physical model when it is calibrated (``use_physical=None``),
    always (True) or never (False)."""

    profile: HardwareProfile
    use_physical: bool | None = None
    tolerance_m: float = TIP_TOLERANCE_M
    max_iterations: int = 20
    model: ArmModel = field(init=False)
    physical: PhysicalArm | None = field(init=False)
    _guess: F64 | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.model = ArmModel(self.profile)
        on = is_calibrated(self.profile) if self.use_physical is None else self.use_physical
        self.physical = PhysicalArm(self.profile) if on else None

    # -- models
    def physical_tip(self, configs: ArrayLike) -> F64:
        """Physical tips (..., 3) in {U} of configurations (..., 4) commanded through the
        profile's actuator map (warm-started from the previous call's first solution)."""
        assert self.physical is not None
        c = np.asarray(configs, dtype=float)
        q = self.model.config_to_motors(c[..., 0], c[..., 1], c[..., 2], c[..., 3]).reshape(-1, 5)
        guess = None if self._guess is None else np.repeat(self._guess[None], len(q), axis=0)
        st = self.physical.solve(q, guess=guess)
        if guess is not None and not st.converged.all():
            st = self.physical.solve(q)  # cold, with the load ramp
        self._guess = st.curvature.reshape(len(q), -1, self.physical.components)[0].copy()
        return st.tip_u.reshape((*c.shape[:-1], 3))

    def predict_u(self, config: ArrayLike) -> F64:
        """The tip the solver's model predicts for configurations (..., 4)."""
        c = np.asarray(config, dtype=float)
        if self.physical is not None:
            return self.physical_tip(c)
        return np.asarray(self.model.tip_position_u(c[..., 0], c[..., 1], c[..., 2], c[..., 3]), dtype=float)

    # -- solve
    def cc_solve(self, point_u: F64, tilt_rad: float | None, *, nearest: bool = False) -> tuple[Config, float]:
        sol = self.model.ik(point_u, frame="U", tilt_rad=tilt_rad, raise_unreachable=not nearest)
        cfg = (float(sol.tilt_rad), float(sol.extension_m), float(sol.kappa_per_m), float(sol.phi_rad))
        return cfg, float(sol.error_m)

    def solve(
        self, point_u: ArrayLike, tilt_rad: float | None = None, *, nearest: bool = False, start: Config | None = None
    ) -> TipSolution:
        """The configuration that puts the tip at ``point_u`` (m, {U}). Raises
        :class:`~tiltx_mission.kinematics.Unreachable` when no model reaches it (constant
        curvature's, with its nearest point), unless ``nearest``: then the nearest configuration. ``start``: a
        configuration to start the physical model's search from (a previous solution nearby)."""
        p = np.asarray(point_u, dtype=float).reshape(3)
        # a point the physical arm reaches may be outside constant curvature's workspace (the arm
        # sags below it): on the physical model the CC solution is only the start
        cc, cc_err = self.cc_solve(p, tilt_rad, nearest=nearest or self.physical is not None)
        cc_tip = np.asarray(self.model.tip_position_u(*cc), dtype=float)
        cc_t = (float(cc_tip[0]), float(cc_tip[1]), float(cc_tip[2]))
        if self.physical is None:
            return TipSolution(cc, "constant_curvature", cc_err, cc, reason="the profile has no calibrated model",
                               tip_u=cc_t)  # fmt: skip
        cfg, err, its, miss, tip, why = self._solve_aim(p, cc, start)
        tip_t = (float(tip[0]), float(tip[1]), float(tip[2]))
        bad = self.model.limit_violations(*cfg)
        if bad:
            why = "the physical model's solution is outside the limits: " + "; ".join(bad)
        if why is not None:
            if nearest and not bad and err < miss:
                # the nearest the physical model brings the tip, nearer than constant curvature's
                # solution lands on it (which can be centimetres off the sagging arm's tip)
                return TipSolution(cfg, "physical", err, cc, miss, its, why, tip_t)
            if not nearest and cc_err > IK_TOLERANCE_M:
                self.cc_solve(p, tilt_rad)  # raises Unreachable: neither model reaches it
            return TipSolution(cc, "constant_curvature", cc_err, cc, miss, its, why, cc_t)
        return TipSolution(cfg, "physical", err, cc, miss, its, None, tip_t)

    def _solve_aim(
        self, p: F64, cc: Config, start: Config | None = None
    ) -> tuple[Config, float, int, float, F64, str | None]:
        """Levenberg–Marquardt on the physical tip over x = (extension, κ cos φ, κ sin φ) at the
        constant-curvature solution's tilt, started from the best of the constant-curvature
        solution and a coarse grid of bends (one batched statics solve): near straight every
        cable is slack (the slack tolerances), the tip does not move with the bend and a
        gradient method started there stalls. Bounds: extension range (held at a bound the step
        pushes against), |κ| ≤ max (scaled back)."""
        g = self.profile.geometry
        kmax = self.profile.limits.max_curvature_per_m
        lo_e, hi_e = g.extension_range_m
        tilt = cc[0]
        half_l2 = 0.5 * g.section_length_m**2
        scale = np.array([1.0, half_l2, half_l2])  # to tip metres
        eps = np.array([1e-5, 2e-3, 2e-3])

        def cfg(x: F64) -> F64:
            return np.stack(
                [
                    np.full(x.shape[:-1], tilt),
                    x[..., 0],
                    np.hypot(x[..., 1], x[..., 2]),
                    np.arctan2(x[..., 2], x[..., 1]),
                ],
                axis=-1,
            )

        def project(x: F64) -> F64:
            x = x.copy()
            x[0] = min(max(x[0], lo_e), hi_e)
            k = math.hypot(x[1], x[2])
            if k > kmax:
                x[1:] *= kmax / k
            return x

        x0 = np.array([cc[1], cc[2] * math.cos(cc[3]), cc[2] * math.sin(cc[3])])
        if start is not None:
            x0 = np.array([start[1], start[2] * math.cos(start[3]), start[2] * math.sin(start[3])])
        self._guess = None
        miss = float(np.linalg.norm(p - self.physical_tip(cfg(np.array([cc[1], cc[2] * math.cos(cc[3]),
                                                                          cc[2] * math.sin(cc[3])])))))  # fmt: skip
        out = self._lm(p, x0, cfg, project, scale, eps, lo_e, hi_e)
        its = out[2]
        if out[1] > self.tolerance_m:
            # restart from the best of a coarse grid: bends on polar rings at the constant-curvature
            # extension and at a quarter, half and three quarters of the range (one batch) — also
            # after a search from a given start (the last correction's), which can stall a few
            # millimetres off where the grid's start gets there
            ks = np.array([1 / 3, 2 / 3, 1.0]) * kmax
            ph = np.radians(np.arange(0, 360, 45))
            bends = np.stack([np.outer(ks, np.cos(ph)).ravel(), np.outer(ks, np.sin(ph)).ravel()], axis=-1)
            exts = np.unique(np.array([x0[0], *(lo_e + f * (hi_e - lo_e) for f in (0.25, 0.5, 0.75))]))
            grid = np.concatenate([np.concatenate([np.full((len(bends), 1), e), bends], axis=1) for e in exts], axis=0)
            self._guess = None
            tips = self.physical_tip(cfg(grid))
            x1 = grid[int(np.argmin(np.linalg.norm(tips - p, axis=-1)))]
            out2 = self._lm(p, x1, cfg, project, scale, eps, lo_e, hi_e)
            its += out2[2]
            if out2[1] < out[1]:
                out = out2
        x, err, _, tip = out
        c = cfg(x)
        conf = (float(c[0]), float(c[1]), float(c[2]), float(c[3]))
        if err > self.tolerance_m:
            return (
                conf,
                err,
                its,
                miss,
                tip,
                (
                    f"the physical model's tip cannot be brought nearer than {err * 1e3:.2f} mm in {its} iterations "
                    f"(the target may be outside the physical arm's reach at tilt {math.degrees(tilt):.1f} deg within "
                    "the limits)"
                ),
            )
        return conf, err, its, miss, tip, None

    def _lm(
        self,
        p: F64,
        x: F64,
        cfg: Callable[[F64], F64],
        project: Callable[[F64], F64],
        scale: F64,
        eps: F64,
        lo_e: float,
        hi_e: float,
    ) -> tuple[F64, float, int, F64]:
        """Levenberg–Marquardt from x; returns (x, error, iterations, tip)."""
        x = project(x)
        pts = np.concatenate([x[None], x[None] + np.diag(eps)])
        t = self.physical_tip(cfg(pts))
        r = p - t[0]
        err = float(np.linalg.norm(r))
        lam = 1e-3
        its = 0
        while err > self.tolerance_m and its < self.max_iterations:
            its += 1
            js = ((t[1:] - t[0]) / eps[:, None]).T / scale  # (3, 3) in scaled variables
            free = np.ones(3, dtype=bool)
            at_lo, at_hi = x[0] <= lo_e + 1e-12, x[0] >= hi_e - 1e-12
            accepted = False
            for _ in range(10):
                a = js.T @ js
                step = np.zeros(3)
                for _k in range(2):  # the extension held at a bound the step pushes against
                    sub = np.ix_(free, free)
                    step = np.zeros(3)
                    step[free] = np.linalg.solve(a[sub] + lam * np.diag(np.diag(a)[free] + 1e-12), (js.T @ r)[free])
                    if free[0] and ((at_lo and step[0] < 0) or (at_hi and step[0] > 0)):
                        free[0] = False
                        continue
                    break
                xt = project(x + step / scale)
                pts = np.concatenate([xt[None], xt[None] + np.diag(eps)])
                tt = self.physical_tip(cfg(pts))
                rt = p - tt[0]
                et = float(np.linalg.norm(rt))
                if et < err:
                    accepted = True
                    lam = max(lam / 3.0, 1e-9)
                    break
                lam *= 10.0
            if not accepted:
                break
            x, t, r, err = xt, tt, rt, et
        return x, err, its, t[0]


@dataclass
class TipCorrector:
    """Closed-loop tip correction: after each move the tip is measured; when it is more than
    ``tolerance_m`` from the target, the point the IK aims at moves by ``B⁻¹ (target − measured)``
    and the arm moves again, at most ``max_iterations`` corrections. ``B`` ≈ d measured / d aim
    starts as the identity (the model is right) and learns the arm's gain by Broyden's update from
    each correction (skipped for steps below ``min_update_m``, where the mocap noise would
    dominate); a step is at most ``max_step_factor`` × the error. The tilt stays the first
    solution's."""

    solver: TipSolver
    target_u: F64
    tilt_rad: float
    tolerance_m: float = 2e-3
    max_iterations: int = 5
    min_update_m: float = 1e-3
    max_step_factor: float = 4.0
    aim_u: F64 = field(init=False)
    gain: F64 = field(init=False)
    errors_m: list[float] = field(default_factory=list)
    configs: list[Config] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)
    _last: tuple[F64, F64] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.target_u = np.asarray(self.target_u, dtype=float).reshape(3)
        self.aim_u = self.target_u.copy()
        self.gain = np.eye(3)

    @property
    def corrections(self) -> int:
        return len(self.configs)

    @property
    def done(self) -> bool:
        return bool(self.errors_m) and self.errors_m[-1] <= self.tolerance_m

    def update(self, measured_u: ArrayLike, start: Config | None = None) -> Config | None:
        """The next configuration to command after a measurement, or None: within tolerance
        (:attr:`done`) or the corrections used up."""
        m = np.asarray(measured_u, dtype=float).reshape(3)
        e = self.target_u - m
        self.errors_m.append(float(np.linalg.norm(e)))
        if self._last is not None:  # Broyden: what the last aim change did to the measured tip
            aim0, m0 = self._last
            da, dm = self.aim_u - aim0, m - m0
            if float(np.linalg.norm(da)) >= self.min_update_m:
                self.gain = self.gain + np.outer(dm - self.gain @ da, da) / float(da @ da)
        if self.done:
            return None
        if self.corrections >= self.max_iterations:
            if not self.reasons:
                sv = np.linalg.svd(self.gain, compute_uv=False)
                self.reasons.append(
                    f"the arm does not follow the model's corrections: it answers an aim change with between "
                    f"{sv[-1]:.2f} and {sv[0]:.2f} of it (slack, friction or sag the model does not have)"
                )
            return None
        try:
            step = np.linalg.solve(self.gain, e)
            if not np.all(np.isfinite(step)) or np.linalg.cond(self.gain) > 1e3:
                raise np.linalg.LinAlgError
        except np.linalg.LinAlgError:
            self.reasons.append("the learned gain became singular: reset to the model's")
            self.gain = np.eye(3)
            step = e
        n = float(np.linalg.norm(step))
        cap = self.max_step_factor * self.errors_m[-1]
        if n > cap:
            step *= cap / n
        self._last = (self.aim_u.copy(), m)
        self.aim_u = self.aim_u + step
        sol = self.solver.solve(self.aim_u, tilt_rad=self.tilt_rad, nearest=True, start=start)
        if sol.reason is not None and self.solver.physical is not None and not self.reasons:
            self.reasons.append(sol.reason)
        self.configs.append(sol.config)
        return sol.config


__all__ = [
    "CALIBRATED_MARKER",
    "TIP_TOLERANCE_M",
    "TipCorrector",
    "TipSolution",
    "TipSolver",
    "is_calibrated",
]
