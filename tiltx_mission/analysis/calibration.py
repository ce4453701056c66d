"""Calibration of the physical arm model from bench logs with motion capture (``tiltx-mission calibrate``).

Data: the propellers-off holds of bench logs (Exp 1): per hold, the motor angles q1..q5 the
profile commanded (``BenchSample.commanded`` through ``ArmModel.config_to_motors``) and the
measured tip in {U} (mean over the hold: mocap {E} in mocap {U}, or the log's measured tip).

Model: :class:`~tiltx_mission.kinematics.physical.PhysicalArm` on the given profile, with the
parameters of :data:`PARAMS` free (``--free``/``--fix``); masses stay as the profile says (weigh
the section), so the stiffness is identified *against the weight*.

Fit: Levenberg–Marquardt (numpy, no scipy) on the tip residuals, each parameter scaled by its
``resolution`` (the uncertainty above which it counts as not identified), Jacobian by forward
differences with the statics warm-started; rigid-chain parameters (telescope and hinge offsets)
reuse the solved section. Uncertainty: covariance s² (JᵀJ)⁻¹ at the solution, s² = RSS/(m − p);
correlations from it.

Refusal (:class:`NotIdentifiable`): before fitting (at the start values, with the assumed noise)
and after (with the residual noise), a parameter whose 1-σ uncertainty exceeds its resolution,
or that lies in a numerical null space of J, is named with its strongest correlation, and the
calibration stops.

Cross-validation: one fold per slice (train on the other slices, predict the held-out slice) or
k folds of points; per-slice mean error before (constant curvature) and after (the fold's
model) on held-out data only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.errors import UserError
from tiltx_mission.kinematics.model import ArmModel
from tiltx_mission.kinematics.physical import (
    ArmState,
    Mechanics,
    PhysicalArm,
    Tolerances,
    mechanics_from_sim,
)
from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]
Progress = Callable[[str], None]


@dataclass(frozen=True)
class ParamSpec:
    name: str
    unit: str
    to_si: float
    """SI per display unit"""
    resolution: float
    """display units: a 1-σ uncertainty above this means the data cannot identify it"""
    rigid: bool = False
    """acts after the section's statics (no new solve for its derivative)"""
    log: bool = False
    """value is a factor on the profile's (display: the value itself)"""


PARAMS: dict[str, ParamSpec] = {
    p.name: p
    for p in [
        ParamSpec("section_length_mm", "mm", 1e-3, 1.0),
        ParamSpec("cable_offset_mm", "mm", 1e-3, 0.3),
        ParamSpec("spool_radius_1_mm", "mm", 1e-3, 0.05),
        ParamSpec("spool_radius_2_mm", "mm", 1e-3, 0.05),
        ParamSpec("spool_radius_3_mm", "mm", 1e-3, 0.05),
        ParamSpec("cable_length_1_mm", "mm", 1e-3, 0.3),
        ParamSpec("cable_length_2_mm", "mm", 1e-3, 0.3),
        ParamSpec("cable_length_3_mm", "mm", 1e-3, 0.3),
        ParamSpec("tilt_offset_deg", "deg", math.pi / 180, 0.2),
        ParamSpec("telescope_offset_mm", "mm", 1e-3, 1.0, rigid=True),
        ParamSpec("hinge_x_mm", "mm", 1e-3, 1.0, rigid=True),
        ParamSpec("hinge_y_mm", "mm", 1e-3, 1.0, rigid=True),
        ParamSpec("hinge_z_mm", "mm", 1e-3, 1.0, rigid=True),
        ParamSpec("backbone_ei_n_mm2", "N mm2", 1.0, 0.1, log=True),
        ParamSpec("tendon_ea_n", "N", 1.0, 0.1, log=True),
        ParamSpec("friction_coefficient", "", 1.0, 0.05),
    ]
}
DEFAULT_FREE = list(PARAMS)
"""Every parameter. (The cable offset is told apart from the spool radii only through the
tendons' stretch, which scales with 1/d² against the bend's 1/d: with stiff tendons the
calibration refuses it, naming the spool radii; ``--fix cable_offset_mm`` then.)"""


class NotIdentifiable(UserError):
    """The data cannot identify a parameter (its name is in the message and in ``names``)."""

    def __init__(self, message: str, names: list[str]) -> None:
        super().__init__(message)
        self.names = names


# ---------------------------------------------------------------------------- data
@dataclass
class BenchData:
    """Holds: motor angles (n, 5), measured tip (n, 3) in {U}, CC model tip (n, 3), labels."""

    q: F64
    measured_u: F64
    model_u: F64
    slice: NDArray[np.int_]
    point_id: list[str]
    tilt_deg: F64
    extension_mm: F64
    repeat: NDArray[np.int_]

    def __len__(self) -> int:
        return len(self.q)

    def take(self, idx: NDArray[np.intp]) -> BenchData:
        return BenchData(
            self.q[idx],
            self.measured_u[idx],
            self.model_u[idx],
            self.slice[idx],
            [self.point_id[i] for i in idx],
            self.tilt_deg[idx],
            self.extension_mm[idx],
            self.repeat[idx],
        )

    @property
    def cases(self) -> list[tuple[float, float]]:
        return sorted({(float(a), float(b)) for a, b in zip(self.tilt_deg, self.extension_mm, strict=True)})


def load_bench_logs(paths: Sequence[str | Path], profile: HardwareProfile, *, settle_s: float = 0.0) -> BenchData:
    """The propellers-off holds of the logs (mocap if the log has it, else the measured tip)."""
    from tiltx_mission.analysis.bench import measurements_from_track, state_track
    from tiltx_mission.analysis.logio import load_log
    from tiltx_mission.mocap.align import relative_track

    model = ArmModel(profile)
    rows: list[tuple[F64, F64, F64, int, str, float, float, int]] = []
    for path in paths:
        log = load_log(path)
        samples = [s for s in log.samples if s.condition == "propellers_off"]
        if not samples:
            raise UserError(f"{path}: no propellers-off /bench/samples (an Exp 1 bench log is needed)")
        if log.mocap:
            t, p, _ = relative_track(log.mocap)
        else:
            t, p, _ = state_track(log)
        if len(t) == 0:
            raise UserError(f"{path}: no measured tip (no /mocap/poses and no measured /manipulator/state)")
        for m in measurements_from_track(samples, t, p, None, settle_s=settle_s):
            if len(m.t_s) == 0:
                continue
            c = m.sample.commanded
            qm = model.config_to_motors(c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad)
            s = m.sample
            rows.append(
                (
                    qm,
                    m.p_u_m.mean(axis=0),
                    np.asarray(s.model_tip_position_u_m, dtype=float),
                    s.slice,
                    s.point_id,
                    s.tilt_deg,
                    s.extension_mm,
                    s.repeat,
                )
            )
    if not rows:
        raise UserError("no held sample point has measurements")
    return BenchData(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]),
        [r[4] for r in rows],
        np.array([r[5] for r in rows], dtype=float),
        np.array([r[6] for r in rows], dtype=float),
        np.array([r[7] for r in rows]),
    )


def synthesize_exp1(
    truth: PhysicalArm,
    model: ArmModel,
    *,
    cases: Sequence[tuple[float, float]] = ((0, 0), (0, 75), (30, 0), (30, 75), (90, 0), (90, 75)),
    repeats: int = 3,
    noise_m: float = 0.2e-3,
    seed: int = 0,
) -> BenchData:
    """An Exp 1 data set (slices 1-4, φ every 30°) measured on ``truth`` with Gaussian noise per
    axis (the mean of a hold's mocap frames)."""
    from tiltx_mission.kinematics.grid import sample_grid

    rng = np.random.default_rng(seed)
    parts = []
    for tilt, ext in cases:
        g = sample_grid(model, math.radians(tilt), ext * 1e-3)
        q = np.array([s.motors_rad for s in g])
        tip = truth.solve(q).tip_u
        for rep in range(1, repeats + 1):
            parts.append((g, q, tip + rng.normal(scale=noise_m, size=tip.shape), tilt, ext, rep))
    return BenchData(
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] for p in parts]),
        np.concatenate([np.array([s.tip_position_u for s in p[0]]) for p in parts]),
        np.concatenate([np.array([s.slice for s in p[0]]) for p in parts]),
        [s.point_id for p in parts for s in p[0]],
        np.concatenate([np.full(len(p[1]), p[3], dtype=float) for p in parts]),
        np.concatenate([np.full(len(p[1]), p[4], dtype=float) for p in parts]),
        np.concatenate([np.full(len(p[1]), p[5]) for p in parts]),
    )


# ---------------------------------------------------------------------------- the parametrised model
class CalibModel:
    """PhysicalArm(profile) with the free parameters as a vector z (display units / resolution)."""

    def __init__(self, profile: HardwareProfile, free: Sequence[str]) -> None:
        unknown = [n for n in free if n not in PARAMS]
        if unknown:
            raise UserError(f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(PARAMS)}")
        self.profile = profile
        self.free = list(free)
        self.specs = [PARAMS[n] for n in self.free]
        self.base_mech = mechanics_from_sim(profile.sim_arm)
        self._cache: dict[tuple[float, ...], tuple[PhysicalArm, F64]] = {}

    def values(self, z: F64) -> dict[str, float]:
        """Display values (deltas, or absolute for the log parameters)."""
        out = {}
        for spec, zi in zip(self.specs, z, strict=True):
            d = float(zi) * spec.resolution
            if spec.log:
                base = self._base_value(spec.name)
                out[spec.name] = base * math.exp(d)
            else:
                out[spec.name] = d + (self.base_mech.friction if spec.name == "friction_coefficient" else 0.0)
        return out

    def _base_value(self, name: str) -> float:
        return self.base_mech.ei * 1e6 if name == "backbone_ei_n_mm2" else self.base_mech.tendon_ea

    def arm(self, z: F64) -> PhysicalArm:
        v = self.values(z)
        si = {n: v[n] * PARAMS[n].to_si for n in v}
        mech = replace(
            self.base_mech,
            ei=si.get("backbone_ei_n_mm2", self.base_mech.ei * 1e6) * 1e-6,
            tendon_ea=si.get("tendon_ea_n", self.base_mech.tendon_ea),
            friction=max(0.0, si.get("friction_coefficient", self.base_mech.friction)),
        )

        def g(n: str) -> float:
            return si.get(n, 0.0)

        tol = Tolerances(
            section_length=g("section_length_mm"),
            cable_offset=g("cable_offset_mm"),
            spool_radius=(g("spool_radius_1_mm"), g("spool_radius_2_mm"), g("spool_radius_3_mm")),
            cable_length=(g("cable_length_1_mm"), g("cable_length_2_mm"), g("cable_length_3_mm")),
            tilt_offset=g("tilt_offset_deg"),
            telescope_offset=g("telescope_offset_mm"),
            hinge_offset=(g("hinge_x_mm"), g("hinge_y_mm"), g("hinge_z_mm")),
        )
        return PhysicalArm(self.profile, mech, tol)

    def predict(self, z: F64, q: F64, guess: F64 | None = None, *, fitting: bool = False) -> tuple[F64, ArmState]:
        """Tips (n, 3) and states; ``fitting``: a short solve without the load ramp (a trial
        step whose statics do not converge quickly is rejected instead)."""
        arm = self.arm(z)
        st = arm.solve(q, guess=guess, max_iter=15, ramp=False) if fitting else arm.solve(q, guess=guess)
        return st.tip_u, st

    def jacobian(self, z: F64, q: F64, state: ArmState) -> F64:
        """d tip / d z, (n·3, p), by the implicit function theorem: the section's equilibrium
        r(u, z) = 0 moves by du = −(∂r/∂u)⁻¹ ∂r/∂z dz (one factorisation for all parameters);
        rigid-chain parameters move only the chain. Forward differences of 1e-3 resolution."""
        from tiltx_mission.kinematics.physical import chain, residual_jacobian

        arm0 = self.arm(z)
        prob0, _, _, _ = arm0.problem(q)
        u = state.curvature
        _, jac_u = residual_jacobian(prob0, u)
        base = state.tip_u.reshape(-1)
        step = 1e-3
        cols = []
        for i, spec in enumerate(self.specs):
            dz = np.zeros_like(z)
            dz[i] = step
            arm = self.arm(z + dz)
            if spec.rigid:
                u1 = u
            else:
                prob, _, _, _ = arm.problem(q)
                r = prob.residual(u).reshape(len(q), -1)
                du = np.linalg.solve(jac_u, -r[..., None])[..., 0]
                u1 = u + du.reshape(u.shape)
            p, rr, _, _ = chain(u1, arm.length / arm.mech.links)
            alpha, beta = arm._true_axes(q)
            tip, _ = arm.to_u(p[:, -1], rr[:, -1], alpha, beta)
            cols.append((tip.reshape(-1) - base) / step)
        return np.stack(cols, axis=1)


# ---------------------------------------------------------------------------- fit
@dataclass
class FitResult:
    free: list[str]
    z: F64
    values: dict[str, float]
    sigma: dict[str, float]
    correlation: F64
    rms_m: float
    iterations: int
    seconds: float
    model: CalibModel

    def strongest_correlations(self, k: int = 5) -> list[tuple[str, str, float]]:
        p = len(self.free)
        pairs = [(self.free[i], self.free[j], float(self.correlation[i, j])) for i in range(p) for j in range(i + 1, p)]
        pairs.sort(key=lambda t: -abs(t[2]))
        return pairs[:k]


def _covariance(jac_z: F64, s2: float) -> tuple[F64, F64, F64]:
    """Covariance of z, its correlation, and the null-space weight of each parameter."""
    _, sv, vt = np.linalg.svd(jac_z, full_matrices=False)
    tiny = sv < sv[0] * 1e-9
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sv) ** 2)
    cov = (vt.T * inv) @ vt * s2
    null = (vt[tiny] ** 2).sum(axis=0) if tiny.any() else np.zeros(jac_z.shape[1])
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(d, d)
    return cov, corr, null


def check_identifiable(model: CalibModel, jac_z: F64, s2: float, where: str) -> tuple[F64, F64]:
    """Raise :class:`NotIdentifiable` naming every parameter the data cannot identify."""
    cov, corr, null = _covariance(jac_z, s2)
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    colnorm = np.linalg.norm(jac_z, axis=0)
    bad = []
    lines = []
    for i, name in enumerate(model.free):
        spec = model.specs[i]
        others = [j for j in range(len(model.free)) if j != i]
        partner = max(others, key=lambda j: abs(corr[i, j])) if others else None
        with_ = (
            f"; it cannot be told apart from {model.free[partner]} (correlation {corr[i, partner]:+.3f})"
            if partner is not None
            else ""
        )
        if colnorm[i] < 1e-12 * max(colnorm.max(), 1e-300):
            bad.append(name)
            lines.append(f"{name}: the data do not depend on it")
        elif null[i] > 0.05:
            bad.append(name)
            lines.append(f"{name}: not determined at all (rank-deficient Jacobian){with_}")
        elif sig[i] > 1.0:
            bad.append(name)
            lines.append(
                f"{name}: uncertainty ±{sig[i] * spec.resolution:.3g} {spec.unit} above the {spec.resolution:g} "
                f"{spec.unit} needed{with_}"
            )
    if bad:
        raise NotIdentifiable(
            f"the data cannot identify {', '.join(bad)} ({where}):\n  "
            + "\n  ".join(lines)
            + "\nfix them (--fix NAME) or add data that moves them (other tilts, extensions, slices)",
            bad,
        )
    return cov, corr


def fit(
    data: BenchData,
    profile: HardwareProfile,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    noise_m: float = 0.5e-3,
    max_iter: int = 25,
    progress: Progress | None = None,
    check: bool = True,
    z0: F64 | None = None,
) -> FitResult:
    """Levenberg–Marquardt fit of the free parameters to the measured tips."""
    t0 = time.perf_counter()
    say = progress or (lambda _s: None)
    model = CalibModel(profile, free)
    p = len(model.free)
    z = np.zeros(p) if z0 is None else z0.copy()
    y = data.measured_u.reshape(-1)
    # repeats share their commands: solve each distinct q once
    uq, inv = np.unique(data.q, axis=0, return_inverse=True)
    inv = inv.reshape(-1)

    def predict(zz: F64, guess: F64 | None = None) -> tuple[F64, ArmState]:
        tip_, st_ = model.predict(zz, uq, guess=guess, fitting=guess is not None)
        if not st_.converged.all():
            return np.full(len(y), np.inf), st_
        return tip_[inv].reshape(-1), st_

    def jacobian(zz: F64, st_: ArmState) -> F64:
        j = model.jacobian(zz, uq, st_).reshape(len(uq), 3, p)
        return j[inv].reshape(-1, p)

    tip, st = predict(z)
    r = y - tip
    cost = float(r @ r)
    jac = jacobian(z, st)
    if check:
        check_identifiable(model, jac, noise_m**2, "before fitting, assuming a noise of "
                           f"{noise_m * 1e3:g} mm")  # fmt: skip
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):
        jtj = jac.T @ jac
        g = jac.T @ r
        improved = False
        for _ in range(10):
            a = jtj + lam * np.diag(np.maximum(np.diag(jtj), 1e-12))
            dz = np.linalg.solve(a, g)
            zt = z + dz
            tip_t, st_t = predict(zt, guess=st.curvature)
            rt = y - tip_t
            ct = float(rt @ rt)
            if ct < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        rel = (cost - ct) / max(cost, 1e-300)
        z, st, r, cost = zt, st_t, rt, ct
        lam = max(lam / 10.0, 1e-9)
        rms = math.sqrt(cost / len(data))
        say(f"  iteration {it}: rms tip error {rms * 1e3:.3f} mm")
        if rel < 1e-5 or np.abs(dz).max() < 1e-4:
            break
        jac = jacobian(z, st)
    jac = jacobian(z, st)
    m = len(y)
    s2 = cost / max(m - p, 1)
    if check:
        cov, corr = check_identifiable(model, jac, s2, "at the solution")
    else:
        cov, corr, _ = _covariance(jac, s2)
    sig_z = np.sqrt(np.maximum(np.diag(cov), 0.0))
    values = model.values(z)
    sigma = {}
    for i, spec in enumerate(model.specs):
        s = sig_z[i] * spec.resolution
        sigma[spec.name] = values[spec.name] * s if spec.log else s  # log params: relative → absolute
    return FitResult(
        model.free,
        z,
        values,
        sigma,
        corr,
        math.sqrt(cost / len(data)),
        it,
        time.perf_counter() - t0,
        model,
    )


# ---------------------------------------------------------------------------- cross-validation
@dataclass
class SliceRow:
    slice: int
    n: int
    before_mm: float
    after_mm: float


@dataclass
class Validation:
    holdout: str
    rows: list[SliceRow] = field(default_factory=list)
    folds: list[FitResult] = field(default_factory=list)

    @property
    def before_mm(self) -> float:
        n = sum(r.n for r in self.rows)
        return sum(r.before_mm * r.n for r in self.rows) / max(n, 1)

    @property
    def after_mm(self) -> float:
        n = sum(r.n for r in self.rows)
        return sum(r.after_mm * r.n for r in self.rows) / max(n, 1)


def cross_validate(
    data: BenchData,
    profile: HardwareProfile,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    holdout: str = "slices",
    folds: int = 4,
    progress: Progress | None = None,
    seed: int = 0,
) -> Validation:
    """Per held-out slice: mean tip error of constant curvature and of the model fitted without it."""
    say = progress or (lambda _s: None)
    if holdout == "slices":
        groups = [np.flatnonzero(data.slice == k) for k in sorted(set(data.slice.tolist()))]
        names = [f"slice {k}" for k in sorted(set(data.slice.tolist()))]
    elif holdout == "points":
        keys = sorted({(pid, t, e) for pid, t, e in zip(data.point_id, data.tilt_deg, data.extension_mm, strict=True)})
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(keys))
        fold_of = {keys[i]: n % folds for n, i in enumerate(order)}
        lab = np.array(
            [fold_of[(pid, t, e)] for pid, t, e in zip(data.point_id, data.tilt_deg, data.extension_mm, strict=True)]
        )
        groups = [np.flatnonzero(lab == f) for f in range(folds)]
        names = [f"fold {f + 1}/{folds} (points)" for f in range(folds)]
    else:
        raise UserError(f"--holdout must be slices or points, not {holdout!r}")
    if len(groups) < 2:
        raise UserError("cross-validation needs at least two slices (or use --holdout points)")
    val = Validation(holdout)
    pred = np.full_like(data.measured_u, np.nan)
    for name, test in zip(names, groups, strict=True):
        train = np.setdiff1d(np.arange(len(data)), test)
        say(f"fold: holding out {name} ({len(test)} holds), fitting on {len(train)}")
        res = fit(data.take(train), profile, free, progress=say, check=False)
        val.folds.append(res)
        pred[test] = res.model.predict(res.z, data.q[test])[0]
    after = np.linalg.norm(pred - data.measured_u, axis=-1)
    before = np.linalg.norm(data.model_u - data.measured_u, axis=-1)
    for k in sorted(set(data.slice.tolist())):
        sel = data.slice == k
        val.rows.append(SliceRow(k, int(sel.sum()), float(before[sel].mean() * 1e3), float(after[sel].mean() * 1e3)))
    return val


# ---------------------------------------------------------------------------- output profile
def calibrated_profile(profile: HardwareProfile, result: FitResult) -> HardwareProfile:
    """The profile with the identified geometry (section length, cable offset, spool radii,
    telescope fixed length, hinge offset) and, in ``sim_arm``, the identified mechanics and the
    offsets that have no geometry field (tilt offset, cable lengths); the other tolerances zero."""
    v = result.values
    g = profile.geometry
    d = profile.drives
    geometry = g.model_copy(
        update={
            "section_length_mm": g.section_length_mm + v.get("section_length_mm", 0.0),
            "cable_offset_mm": g.cable_offset_mm + v.get("cable_offset_mm", 0.0),
            "telescope_fixed_length_mm": g.telescope_fixed_length_mm + v.get("telescope_offset_mm", 0.0),
            "hinge_offset": g.hinge_offset.model_copy(
                update={
                    "x_mm": g.hinge_offset.x_mm + v.get("hinge_x_mm", 0.0),
                    "y_mm": g.hinge_offset.y_mm + v.get("hinge_y_mm", 0.0),
                    "z_mm": g.hinge_offset.z_mm + v.get("hinge_z_mm", 0.0),
                }
            ),
        }
    )
    drives = d.model_copy(
        update={
            "spool_radius_mm": tuple(d.spool_radius_mm[i] + v.get(f"spool_radius_{i + 1}_mm", 0.0) for i in range(3))
        }
    )
    sim = profile.sim_arm.model_copy(
        update={
            "backbone_ei_n_mm2": v.get("backbone_ei_n_mm2", profile.sim_arm.backbone_ei_n_mm2),
            "tendon_ea_n": v.get("tendon_ea_n", profile.sim_arm.tendon_ea_n),
            "friction_coefficient": max(0.0, v.get("friction_coefficient", profile.sim_arm.friction_coefficient)),
            "section_length_error_mm": 0.0,
            "cable_offset_error_mm": 0.0,
            "spool_radius_error_mm": (0.0, 0.0, 0.0),
            "cable_length_error_mm": tuple(v.get(f"cable_length_{i + 1}_mm", 0.0) for i in range(3)),
            "tilt_offset_deg": v.get("tilt_offset_deg", 0.0),
            "telescope_offset_mm": 0.0,
            "hinge_offset_error_mm": (0.0, 0.0, 0.0),
        }
    )
    return profile.model_copy(
        update={
            "name": f"{profile.name}-calibrated",
            "description": (profile.description + " (calibrated by tiltx-mission calibrate)").strip(),
            "calibrated": True,
            "geometry": geometry,
            "drives": drives,
            "sim_arm": sim,
        }
    )


def write_profile(profile: HardwareProfile, path: str | Path, header: str = "") -> Path:
    """The profile as YAML (validated again on the way back)."""
    from io import StringIO

    from ruamel.yaml import YAML

    y = YAML()
    y.default_flow_style = None
    buf = StringIO()
    y.dump(profile.model_dump(mode="json"), buf)
    out = Path(path)
    text = "".join(f"# {line}\n" for line in header.splitlines()) + buf.getvalue()
    out.write_text(text)
    from tiltx_mission.profile import load_profile

    load_profile(out)
    return out


__all__ = [
    "DEFAULT_FREE",
    "PARAMS",
    "BenchData",
    "CalibModel",
    "FitResult",
    "Mechanics",
    "NotIdentifiable",
    "SliceRow",
    "Validation",
    "calibrated_profile",
    "cross_validate",
    "fit",
    "load_bench_logs",
    "synthesize_exp1",
    "write_profile",
]
