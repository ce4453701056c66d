"""`ArmModel`: the Tilt-X kinematics for one hardware profile (conventions: see the package docs)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.kinematics.actuators import ActuatorMap
from tiltx_mission.kinematics.forward import chain_transforms, pose_batch, tip_positions
from tiltx_mission.kinematics.inverse import IK_TOLERANCE_M, Bounds, IKSolution, InverseSolver, Unreachable
from tiltx_mission.kinematics.limits import Limits
from tiltx_mission.messages import ArmConfig
from tiltx_mission.profile import HardwareProfile, default_profile

F64 = NDArray[np.float64]
Frame = Literal["U", "H"]


@dataclass(frozen=True)
class StowedConfig:
    """A configuration (SI). ``ArmModel.stowed``: the stow tilt, extension min, straight (κ = 0, φ = 0)."""

    tilt_rad: float
    extension_m: float
    kappa_per_m: float = 0.0
    phi_rad: float = 0.0

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.tilt_rad, self.extension_m, self.kappa_per_m, self.phi_rad)

    def to_msg(self) -> ArmConfig:
        return ArmConfig(
            tilt_rad=self.tilt_rad, extension_m=self.extension_m, kappa_per_m=self.kappa_per_m, phi_rad=self.phi_rad
        )


def config_to_msg(tilt_rad: float, extension_m: float, kappa_per_m: float, phi_rad: float) -> ArmConfig:
    """Scalars → :class:`tiltx_mission.messages.ArmConfig`."""
    return ArmConfig(
        tilt_rad=float(tilt_rad), extension_m=float(extension_m), kappa_per_m=float(kappa_per_m), phi_rad=float(phi_rad)
    )


def config_from_msg(msg: ArmConfig) -> tuple[float, float, float, float]:
    """:class:`ArmConfig` → (tilt_rad, extension_m, kappa_per_m, phi_rad)."""
    return (msg.tilt_rad, msg.extension_m, msg.kappa_per_m, msg.phi_rad)


def _f64(*args: ArrayLike) -> list[F64]:
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
    return [np.asarray(a) for a in arrays]


class ArmModel:
    """Forward/inverse kinematics, actuator maps and limits of Tilt-X for a hardware profile.

    Every method broadcasts its array arguments (scalars in → scalar-shaped arrays out); SI units:
    tilt α [rad], extension β [m], curvature κ [1/m], bend-plane angle φ [rad]."""

    def __init__(self, profile: HardwareProfile | None = None) -> None:
        self.profile = profile if profile is not None else default_profile()
        g = self.profile.geometry
        self.s = g.s_m
        self.length = g.section_length_m
        self.hinge_offset = g.hinge_offset.m
        self.actuators = ActuatorMap(self.profile)
        self.limits = Limits(self.profile)
        self._bounds = Bounds(
            s=self.s,
            length=self.length,
            tilt=g.tilt_range_rad,
            extension=g.extension_range_m,
            kappa_max=self.profile.limits.max_curvature_per_m,
        )
        self._ik = InverseSolver(self._bounds, self._tip_h)
        self._stowed: StowedConfig | None = None

    # ------------------------------------------------------------------ forward
    @property
    def stowed(self) -> StowedConfig:
        """The stowed configuration: telescope in, straight, at the stow tilt. That is
        ``geometry.stow_tilt_deg`` when set; else ``tilt_min_deg`` (straight down) when the tip
        then clears the ground by ``airframe.min_ground_clearance_mm`` with the vehicle on its
        landing gear, else the smallest tilt that does (whole degrees, rounded up): the failsafe
        retracts to this stow before the vehicle lands, so it must clear the ground. When no tilt
        clears it, ``tilt_min_deg`` (``validate`` refuses every flying mission then). On a
        calibrated profile the tip must clear on the calibrated model too (the lower tip)."""
        if self._stowed is None:
            g, af = self.profile.geometry, self.profile.airframe
            tilt = self._bounds.tilt[0]
            if g.stow_tilt_deg is not None:
                tilt = math.radians(g.stow_tilt_deg)
            elif (
                t := self.clearing_tilt_rad(af.gear_height_m, af.min_ground_clearance_m, self._calibrated_tips())
            ) is not None:
                tilt = t
            self._stowed = StowedConfig(tilt_rad=tilt, extension_m=self._bounds.extension[0])
        return self._stowed

    def _calibrated_tips(self) -> Callable[[F64], F64] | None:
        """The calibrated model's tips (N, 3) in {U} of configurations (N, 4), on a calibrated
        profile (None otherwise)."""
        from tiltx_mission.kinematics.tip import TipSolver, is_calibrated

        return TipSolver(self.profile).physical_tip if is_calibrated(self.profile) else None

    def clearing_tilt_rad(
        self, hub_height_m: float, clearance_m: float, tips_u: Callable[[F64], F64] | None = None
    ) -> float | None:
        """The smallest tilt (telescope in, straight) whose tip clears the ground by
        ``clearance_m`` with the hub ``hub_height_m`` above it (vehicle level), in whole degrees
        from ``tilt_min_deg`` (which is returned when it clears), within the tilt range; None
        when no tilt does. ``tips_u``: another model's tips (N, 3) in {U} of configurations
        (N, 4) (the calibrated model's), judged too: the lower of the two tips must clear."""
        lo, hi = self._bounds.tilt
        ext = self._bounds.extension[0]
        first = math.ceil(math.degrees(lo) - 1e-9)
        tilts = np.radians(np.arange(first, math.degrees(hi) + 1e-9, 1.0))
        tilts = np.concatenate([[lo], tilts[tilts > lo]])
        z = self.tip_position_u(tilts, ext, 0.0, 0.0)[:, 2]
        if tips_u is not None:
            cfg = np.stack([tilts, np.full_like(tilts, ext), np.zeros_like(tilts), np.zeros_like(tilts)], axis=1)
            z = np.minimum(z, np.asarray(tips_u(cfg), dtype=float).reshape(-1, 3)[:, 2])
        ok = hub_height_m + z >= clearance_m
        return float(tilts[int(np.argmax(ok))]) if ok.any() else None

    def _poses(self, offset: tuple[float, float, float], *cfg: ArrayLike) -> F64:
        a, b, k, p = _f64(*cfg)
        shape = a.shape
        flat = [np.ascontiguousarray(x).reshape(-1) for x in (a, b, k, p)]
        out = pose_batch(*flat, s=self.s, length=self.length, offset=offset)
        return out.reshape((*shape, 4, 4))

    def fk(self, tilt_rad: ArrayLike, extension_m: ArrayLike, kappa_per_m: ArrayLike, phi_rad: ArrayLike) -> F64:
        """T_UE, (..., 4, 4): pose of the tip frame {E} in {U}."""
        return self._poses(self.hinge_offset, tilt_rad, extension_m, kappa_per_m, phi_rad)

    def fk_hinge(self, tilt_rad: ArrayLike, extension_m: ArrayLike, kappa_per_m: ArrayLike, phi_rad: ArrayLike) -> F64:
        """T_HE, (..., 4, 4): pose of {E} in the hinge frame {H}."""
        return self._poses((0.0, 0.0, 0.0), tilt_rad, extension_m, kappa_per_m, phi_rad)

    def disc_pose_u(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> F64:
        """Pose of the tip *disc* in {U}, (..., 4, 4): T_UE · R_z(φ).

        The paper's {E} turns about the backbone with φ even when the section is straight
        (R_TE(κ = 0) = diag(1, −1, −1) · R_z(−φ)); the disc at the tip does not. Its frame is
        R_TE · R_z(φ) = R_z(φ) R_y(−κℓ) R_z(−φ) · diag(1, −1, −1) (the twist-free constant-curvature
        frame): the same position, z the same tangent, x and y independent of φ at κ = 0. Use it
        to compare with a measured tip orientation (motion capture)."""
        a, b, k, p = _f64(tilt, ext, kappa, phi)
        t = self.fk(a, b, k, p)
        c, s = np.cos(p)[..., None], np.sin(p)[..., None]
        x, y = t[..., :3, 0].copy(), t[..., :3, 1].copy()
        t[..., :3, 0] = c * x + s * y
        t[..., :3, 1] = -s * x + c * y
        return t

    def tip_position_u(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> F64:
        """Tip position in {U}, (..., 3)."""
        a, b, k, p = _f64(tilt, ext, kappa, phi)
        return tip_positions(a, b, k, p, s=self.s, length=self.length, offset=self.hinge_offset)

    def _tip_h(self, a: F64, b: F64, k: F64, p: F64) -> F64:
        return tip_positions(a, b, k, p, s=self.s, length=self.length, offset=(0.0, 0.0, 0.0))

    def frames(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> dict[str, F64]:
        """Poses of {U}, {H}, {B}, {T}, {E} in {U}, each (..., 4, 4)."""
        a, b, k, p = _f64(tilt, ext, kappa, phi)
        f = chain_transforms(a, b, k, p, s=self.s, length=self.length, offset=self.hinge_offset)
        t_uh = f["UH"]
        t_ub = t_uh @ f["HB"]
        t_ut = t_ub @ f["BT"]
        t_ue = t_ut @ f["TE"]
        eye = np.broadcast_to(np.eye(4), t_uh.shape).copy()
        return {"U": eye, "H": t_uh, "B": t_ub, "T": t_ut, "E": t_ue}

    def backbone_points_u(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike, n: int = 16) -> F64:
        """Centreline for drawing, (..., n, 3) in {U}: the hinge, then n − 1 points along the
        section's arc from {T} (base) to {E} (tip). The telescope is the segment hinge → point 1."""
        if n < 3:
            raise ValueError("backbone_points_u needs n >= 3")
        a, b, k, p = _f64(tilt, ext, kappa, phi)
        arcs = np.linspace(0.0, self.length, n - 1)
        pts = np.empty((*a.shape, n, 3))
        pts[..., 0, :] = np.array([self.hinge_offset[0], self.hinge_offset[1], -self.hinge_offset[2]])
        # the point at arc length σ is the tip of a section of length σ with the same κ, φ
        pts[..., 1:, :] = tip_positions(
            a[..., None], b[..., None], k[..., None], p[..., None], s=self.s, length=arcs, offset=self.hinge_offset
        )
        return pts

    # ------------------------------------------------------------------ actuators
    def tendon_deltas(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> F64:
        """Δl_1..3 [m], (..., 3), eq Del_L_all; positive = cable paid out."""
        return self.actuators.tendon_deltas(*_f64(tilt, ext, kappa, phi))

    def config_to_motors(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> F64:
        """q1..q5 [rad], (..., 5), bus order ``SERVO_ROLES`` (tendon1..3, tilt, telescope)."""
        return self.actuators.config_to_motors(*_f64(tilt, ext, kappa, phi))

    def motors_to_config(self, q: ArrayLike) -> tuple[F64, F64, F64, F64]:
        """(tilt, extension, κ ≥ 0, φ) from q1..q5 (..., 5); φ = 0 when straight."""
        return self.actuators.motors_to_config(np.asarray(q, dtype=np.float64))

    # ------------------------------------------------------------------ limits
    def within_limits(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> NDArray[np.bool_]:
        """True where a configuration passes every limit (..., bool)."""
        return self.motors_within_limits(tilt, ext, kappa, phi)[1]

    def motors_within_limits(
        self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike
    ) -> tuple[F64, NDArray[np.bool_]]:
        """``config_to_motors`` and ``within_limits`` together, from one evaluation of the tendon
        map (the controller's per-tick path): q1..q5 (..., 5) and the pass mask (..., bool)."""
        a, b, k, p = _f64(tilt, ext, kappa, phi)
        tendon = self.actuators.tendon_deltas(a, b, k, p)
        finite = np.isfinite(a) & np.isfinite(b) & np.isfinite(k) & np.isfinite(p)
        return self.actuators.motors_from_deltas(a, b, tendon), finite & self.limits.masks(a, b, k, tendon)

    def limit_violations(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> list[str]:
        """One human-readable line per violated limit (empty when all pass)."""
        a, b, k, p = _f64(tilt, ext, kappa, phi)
        bad = []
        for name, v in (("tilt", a), ("extension", b), ("curvature", k), ("bend-plane angle", p)):
            if not np.all(np.isfinite(v)):
                bad.append(f"{name} is not a finite number")
        if bad:
            return bad
        return self.limits.violations(a, b, k, self.actuators.tendon_deltas(a, b, k, p))

    def check_limits(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> None:
        """Raise :class:`LimitError` naming every violated limit and by how much."""
        msgs = self.limit_violations(tilt, ext, kappa, phi)
        if msgs:
            raise LimitError("; ".join(msgs))

    # ------------------------------------------------------------------ inverse
    def ik(
        self,
        target: ArrayLike,
        frame: Frame = "U",
        tilt_rad: float | None = None,
        extension_m: float | None = None,
        *,
        approach: ArrayLike | None = None,
        raise_unreachable: bool = True,
    ) -> IKSolution:
        """Configuration(s) putting the tip at ``target`` ((..., 3) m, in {U} or {H}).

        ``tilt_rad`` / ``extension_m`` fix that variable; otherwise the least-bending policy
        (package docs) chooses it. Unreachable targets raise :class:`Unreachable` (nearest
        point and distance) unless ``raise_unreachable=False``, which returns the nearest
        configurations with ``reachable`` False and ``error_m`` the distance.

        ``approach`` ((3,) or (..., 3), in ``frame``): a preferred direction of the tip tangent.
        With tilt and extension both free, of the one-parameter family of solutions the one whose
        tangent is nearest this direction is taken (position stays exact; the direction is met
        only as well as 4 DOF allow, see ``approach_error_rad``). With tilt or extension given
        the solution is unique and the direction is only reported."""
        if frame not in ("U", "H"):
            raise UserError(f"frame must be 'U' or 'H', not {frame!r}")
        t = np.asarray(target, dtype=np.float64)
        if t.shape[-1:] != (3,):
            raise UserError(f"target must have 3 components (x, y, z), got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise UserError("target is not a finite number")
        for name, v, (lo, hi), unit, scale in (
            ("tilt", tilt_rad, self._bounds.tilt, "deg", 180 / math.pi),
            ("extension", extension_m, self._bounds.extension, "mm", 1e3),
        ):
            if v is not None and not (lo - 1e-9 <= v <= hi + 1e-9):
                raise LimitError(
                    f"{name} {v * scale:.1f} {unit} outside the range {lo * scale:.1f}..{hi * scale:.1f} {unit}"
                )
        shape = t.shape[:-1]
        flat = t.reshape(-1, 3)
        off = np.array([self.hinge_offset[0], self.hinge_offset[1], -self.hinge_offset[2]])
        p_h = flat - off if frame == "U" else flat
        app = None
        if approach is not None:
            app = np.broadcast_to(np.asarray(approach, dtype=np.float64), t.shape).reshape(-1, 3)
            norm = np.linalg.norm(app, axis=-1, keepdims=True)
            if not np.all(np.isfinite(app)) or np.any(norm == 0):
                raise UserError("approach must be a finite, non-zero direction")
            app = app / norm
        a, b, k, ph = self._ik.solve_h(p_h, tilt_rad, extension_m, app if tilt_rad is None else None)
        tip = self._tip_h(a, b, k, ph)
        err = np.linalg.norm(tip - p_h, axis=-1)
        ok = (err <= IK_TOLERANCE_M) & self.within_limits(a, b, k, ph)
        if not np.all(ok):
            bad = np.flatnonzero(~ok)
            na, nb, nk, nph = self._ik.nearest(p_h[bad], tilt_rad, extension_m)
            a, b, k, ph = (x.copy() for x in (a, b, k, ph))
            a[bad], b[bad], k[bad], ph[bad] = na, nb, nk, nph
            tip = self._tip_h(a, b, k, ph)
            err = np.linalg.norm(tip - p_h, axis=-1)
            # the search also rescues targets the closed forms missed at a bound edge
            ok[bad] = (err[bad] <= IK_TOLERANCE_M) & self.within_limits(na, nb, nk, nph)
        app_err = None
        if app is not None:
            tangent = self.fk_hinge(a, b, k, ph)[..., :3, 2]
            cross = np.linalg.norm(np.cross(tangent, app), axis=-1)
            app_err = np.arctan2(cross, (tangent * app).sum(-1)).reshape(shape)  # accurate near 0 and π
        sol = IKSolution(
            tilt_rad=a.reshape(shape),
            extension_m=b.reshape(shape),
            kappa_per_m=k.reshape(shape),
            phi_rad=ph.reshape(shape),
            error_m=err.reshape(shape),
            reachable=ok.reshape(shape),
            tip_u=(tip + off).reshape((*shape, 3)),
            approach_error_rad=app_err,
        )
        if raise_unreachable and not np.all(ok):
            nearest = (tip + off if frame == "U" else tip).reshape((*shape, 3))
            dist = np.where(ok, 0.0, err).reshape(shape)
            raise Unreachable(
                self._unreachable_message(flat, ~ok, nearest.reshape(-1, 3), err, frame, p_h),
                nearest,
                dist,
                ~ok.reshape(shape),
                sol,
                frame,
            )
        return sol

    def _unreachable_message(
        self, targets: F64, bad: NDArray[np.bool_], nearest: F64, err: F64, frame: str, p_h: F64
    ) -> str:
        idx = np.flatnonzero(bad)
        i = int(idx[0])
        far = self.s + self._bounds.extension[1] + self.length
        reason = ""
        if np.linalg.norm(p_h[i]) > far:
            reason = f" (farther from the hinge than the straight arm at full extension, {far * 1e3:.1f} mm)"
        fmt = ", ".join(f"{v * 1e3:.1f}" for v in targets[i])
        near = ", ".join(f"{v * 1e3:.1f}" for v in nearest[i])
        head = f"target ({fmt}) mm in {{{frame}}} is unreachable{reason}: nearest reachable point ({near}) mm, "
        head += f"{err[i] * 1e3:.2f} mm away"
        if len(idx) > 1:
            head += f" ({len(idx)} of {len(targets)} targets unreachable)"
        return head
