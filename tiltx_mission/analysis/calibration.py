"""Calibration of the physical arm model from bench logs with motion capture (``tiltx-mission calibrate``).

Data: the propellers-off holds of bench logs (Exp 1): per hold, the motor angles q1..q5 the
profile commanded (``BenchSample.commanded`` through ``ArmModel.config_to_motors``) and the
measured tip in {U} (mean over the settled part of the hold: mocap {E} in mocap {U}, or the log's
measured tip). When each hold has settled is read from the tip's own motion
(:func:`settle_time`) unless a fixed settle time is given.

Model: :class:`~tiltx_mission.kinematics.physical.PhysicalArm` on the given profile, with the
parameters of :data:`PARAMS` free (``--free``/``--fix``); masses stay as the profile says (weigh
the section), so the stiffness is identified *against the weight*.

Fit: Levenberg–Marquardt with bounds (numpy, no scipy): each parameter is scaled by its
``resolution`` (the uncertainty above which it counts as not identified) and kept within the
profile's ``tolerances`` (lengths and offsets ± their tolerance, friction in [0, max], the
stiffnesses as log factors within a ratio, so positive); a step is projected onto the bounds and
a parameter held at a bound by the gradient leaves the step (active set). The Jacobian by the
implicit function theorem on the section's equilibrium, one factorisation per iteration;
rigid-chain parameters (telescope and hinge offsets) reuse the solved section. Converged when an
iteration lowers the cost by less than 1e-6 of it, the step is below 1e-3 of every resolution, or
no step lowers it; a fit stopped by ``max_iter`` is *not converged*, and says so.

Uncertainty: covariance s² (JᵀJ)⁻¹ over the parameters not at a bound, s² = RSS/(m − p);
correlations from it. Each parameter is *identified* (a finite 1-σ at or below its resolution),
*at bound* (no ± value: the data would take it beyond the build's tolerance), or *not identified*
(its 1-σ above its resolution, or a direction of JᵀJ's null space).

Refusal (:class:`NotIdentifiable`): before fitting (at the start values, with the assumed noise)
and after (with the residual noise) a parameter not identified stops the calibration, with the
smallest set of parameters whose fixing makes the rest identified (:func:`smallest_fix`, an
exhaustive search up to three, then greedy) and the data that would identify them all
(:func:`data_suggestions`: the Exp 1 case, slices and number of holds, from the Jacobian at
cases the data lack).

Cross-validation: one fold per slice (train on the other slices, predict the held-out slice) or
k folds of points; per-slice mean error before (constant curvature) and after (the fold's
model) on held-out data only.
"""

from __future__ import annotations

import itertools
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
from tiltx_mission.messages import ManipulatorState
from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]
Progress = Callable[[str], None]

IDENTIFIED = "identified"
AT_BOUND = "at bound"
NOT_IDENTIFIED = "not identified"
FTOL = 1e-6
"""Converged when an iteration lowers the cost by less than this fraction of it."""
XTOL = 1e-3
"""... or moves no parameter by more than this fraction of its resolution."""
DEFAULT_MAX_ITER = 50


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
    delta: bool = True
    """displayed as true minus nominal (else the value itself)"""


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
        ParamSpec("backbone_ei_n_mm2", "N mm2", 1.0, 0.1, log=True, delta=False),
        ParamSpec("tendon_ea_n", "N", 1.0, 0.1, log=True, delta=False),
        ParamSpec("friction_coefficient", "", 1.0, 0.05, delta=False),
    ]
}
DEFAULT_FREE = list(PARAMS)
"""Every parameter. (The cable offset is told apart from the spool radii only through the
tendons' stretch, which scales with 1/d² against the bend's 1/d: with stiff tendons the
calibration refuses it, naming the spool radii; ``--fix cable_offset_mm`` then.)"""


def parameter_bounds(profile: HardwareProfile) -> dict[str, tuple[float, float]]:
    """Each parameter's range in display units, from the profile's ``tolerances``: deltas
    ± their tolerance, the stiffnesses within a ratio of ``sim_arm``'s, friction in [0, max]."""
    t = profile.tolerances
    sim = profile.sim_arm
    out = {
        "section_length_mm": t.section_length_mm,
        "cable_offset_mm": t.cable_offset_mm,
        "tilt_offset_deg": t.tilt_offset_deg,
        "telescope_offset_mm": t.telescope_offset_mm,
    }
    for i in (1, 2, 3):
        out[f"spool_radius_{i}_mm"] = t.spool_radius_mm
        out[f"cable_length_{i}_mm"] = t.cable_length_mm
    for a in "xyz":
        out[f"hinge_{a}_mm"] = t.hinge_offset_mm
    b = {k: (-v, v) for k, v in out.items()}
    b["backbone_ei_n_mm2"] = (sim.backbone_ei_n_mm2 / t.backbone_ei_ratio, sim.backbone_ei_n_mm2 * t.backbone_ei_ratio)
    b["tendon_ea_n"] = (sim.tendon_ea_n / t.tendon_ea_ratio, sim.tendon_ea_n * t.tendon_ea_ratio)
    b["friction_coefficient"] = (0.0, t.friction_coefficient_max)
    return b


class NotIdentifiable(UserError):
    """The data cannot identify a parameter (its name is in the message and in ``names``);
    ``fix``: the smallest set whose fixing makes the others identified; ``suggestions``: data
    that would identify them all."""

    def __init__(
        self, message: str, names: list[str], fix: list[str] | None = None, suggestions: list[str] | None = None
    ) -> None:
        super().__init__(message)
        self.names = names
        self.fix = fix or []
        self.suggestions = suggestions or []


class NotConverged(UserError):
    """The fit stopped at its iteration cap (``--max-iter``); no profile is written unless asked."""


# ---------------------------------------------------------------------------- data
@dataclass
class SettleReport:
    """When the holds settled. Per hold used: ``settle_s``, the time from the hold's start to its
    settled part, and ``servo_s``, to the servos at their goals (NaN where the log has no servo
    angles); ``dropped_servo`` / ``dropped_tip``: holds left out (servos not at their goals, or the
    tip not at rest, for :data:`SETTLE_MIN_SAMPLES` tip samples at the end); ``fixed_s``: a given
    settle time (no detection)."""

    settle_s: F64 = field(default_factory=lambda: np.zeros(0))
    servo_s: F64 = field(default_factory=lambda: np.zeros(0))
    dropped_servo: list[str] = field(default_factory=list)
    dropped_tip: list[str] = field(default_factory=list)
    fixed_s: float | None = None
    hold_s: float = 0.0

    @property
    def dropped(self) -> list[str]:
        return self.dropped_servo + self.dropped_tip

    def summary(self) -> str:
        if self.fixed_s is not None:
            return f"settle time {self.fixed_s:g} s (given) skipped at the start of every hold"
        if len(self.settle_s) == 0:
            return "settle time: no hold settled"
        q = np.percentile(self.settle_s, [50, 90, 100])
        text = (
            f"settled (servos at their goals, then the measured tip at rest) after: median {q[0]:.2f} s, "
            f"90 % {q[1]:.2f} s, max {q[2]:.2f} s of the {self.hold_s:.3g} s holds"
        )
        sv = self.servo_s[np.isfinite(self.servo_s)]
        if len(sv):
            qs = np.percentile(sv, [50, 90, 100])
            text += f" (servos at their goals: median {qs[0]:.2f} s, 90 % {qs[1]:.2f} s, max {qs[2]:.2f} s)"
        n = len(self.settle_s) + len(self.dropped)
        if self.dropped_servo:
            text += (
                f"; {len(self.dropped_servo)} of {n} holds left out whose servos reached their goals too late "
                f"(fewer than {SETTLE_MIN_SAMPLES} tip samples after), e.g. {self.dropped_servo[0]}"
            )
        if self.dropped_tip:
            text += (
                f"; {len(self.dropped_tip)} of {n} holds left out whose tip was not at rest for "
                f"{SETTLE_MIN_SAMPLES} samples at their end, e.g. {self.dropped_tip[0]}"
            )
        return text + "; --settle-s S sets a fixed time instead"


SERVO_AT_GOAL_RAD = math.radians(0.5)
"""Settle detection: a servo is at its goal within this motor angle (the XL330 reads 0.088°)."""


def servo_track(states: Sequence[ManipulatorState]) -> tuple[F64, F64]:
    """Times (n,) and measured motor angles (n, 5) in bus order of the states that have all five."""
    from tiltx_mission.profile import SERVO_ROLES

    t: list[float] = []
    q: list[list[float]] = []
    for st in states:
        pos = {sv.role: sv.position_rad for sv in st.servos}
        if all(pos.get(r) is not None for r in SERVO_ROLES):
            t.append(st.t_s)
            q.append([float(pos[r]) for r in SERVO_ROLES])  # type: ignore[arg-type]
    return np.array(t, dtype=float), np.array(q, dtype=float).reshape(-1, 5)


def servo_arrival(t_s: F64, q: F64, goal: F64, t_start_s: float, t_end_s: float) -> float | None:
    """When the servos reached the hold's motor angles ``goal`` (5,): seconds from the hold's start
    to the first servo reading after the last one off the goal by more than
    :data:`SERVO_AT_GOAL_RAD` (0 if none is off); NaN: no reading in the hold; None: the last
    reading in the hold is off (the servos had not arrived)."""
    sel = (t_s >= t_start_s) & (t_s <= t_end_s)
    if not sel.any():
        return math.nan
    ts, qs = t_s[sel], q[sel]
    off = np.flatnonzero(np.abs(qs - goal).max(axis=1) > SERVO_AT_GOAL_RAD)
    if len(off) == 0:
        return 0.0
    if off[-1] == len(ts) - 1:
        return None
    return float(ts[off[-1] + 1] - t_start_s)


SETTLE_SIGMAS = 3.0
"""Settle detection: a sample is off the tip's rest position when it is farther than this many
times the track's noise (the norm of the per-axis σ: a sample at rest is that far once in ~10⁴)."""
SETTLE_FLOOR_M = 20e-6
"""... and farther than this (noise-free tracks, e.g. the measured tip of /manipulator/state)."""
SETTLE_MIN_SAMPLES = 3
"""A hold is settled when at least this many samples at its end are at rest."""


def track_noise(holds: Sequence[F64]) -> F64:
    """Per-axis noise σ (3,) of a tip track, from the successive differences in the second half
    of each hold (pooled, robust: 1.4826 · MAD / √2)."""
    # a hold of SETTLE_MIN_SAMPLES samples (short holds, or a coarse track: the log at a high
    # --time-scale) gives one difference; leaving such holds out took the noise for zero and every
    # noisy sample for motion
    diffs = [np.diff(h[len(h) // 2 :], axis=0) for h in holds if len(h) >= SETTLE_MIN_SAMPLES]
    if not diffs:
        return np.zeros(3)
    d = np.concatenate(diffs)
    if len(d) == 0:
        return np.zeros(3)
    out: F64 = 1.4826 * np.median(np.abs(d - np.median(d, axis=0)), axis=0) / math.sqrt(2.0)
    return out


def _rest_group(p: F64, end: int, thr: float) -> int:
    """The first index k of the samples p[k:end] at rest together: grown back from ``end`` while
    the next earlier sample is within ``thr`` of the group's median (re-taken as the group doubles)."""
    k = end - 1
    ref = p[k]
    size_at_ref = 1
    while k > 0 and np.linalg.norm(p[k - 1] - ref) <= thr:
        k -= 1
        if end - k >= 2 * size_at_ref:
            ref = np.median(p[k:end], axis=0)
            size_at_ref = end - k
    return k


def settle_time(t_s: F64, p_m: F64, noise_m: F64 | float, t_start_s: float | None = None) -> float | None:
    """When a hold's tip came to rest, from its measured track ``t_s`` (n,), ``p_m`` (n, 3) and
    the track's per-axis noise σ ``noise_m``: seconds from the hold's start (``t_start_s``, default
    the first sample) to the first sample of the hold's final rest — the last run of samples each
    within :data:`SETTLE_SIGMAS` · ‖σ‖ (+ :data:`SETTLE_FLOOR_M`) of the run's median, grown back
    from the hold's end. None: that run has fewer than :data:`SETTLE_MIN_SAMPLES` samples (the tip
    was still moving, or came to rest too late to tell)."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(p_m, dtype=float).reshape(-1, 3)
    n = len(t)
    if n < SETTLE_MIN_SAMPLES:
        return None
    t0 = float(t[0]) if t_start_s is None else float(t_start_s)
    sig = float(np.sqrt(np.sum(np.square(np.broadcast_to(np.asarray(noise_m, dtype=float), (3,))))))
    thr = SETTLE_SIGMAS * sig + SETTLE_FLOOR_M
    k = _rest_group(p, n, thr)
    if n - k < SETTLE_MIN_SAMPLES:
        return None
    return max(0.0, float(t[k]) - t0)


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
    settle: SettleReport | None = None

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


def load_bench_logs(
    paths: Sequence[str | Path], profile: HardwareProfile, *, settle_s: float | None = None
) -> BenchData:
    """The propellers-off holds of the logs (mocap if the log has it, else the measured tip).
    ``settle_s``: skip that much of every hold; None (the default): detect when each hold settled
    from the tip's motion (:func:`settle_time`) and leave out holds still moving at their end."""
    from tiltx_mission.analysis.bench import measurements_from_track, state_track
    from tiltx_mission.analysis.logio import load_log
    from tiltx_mission.mocap.align import relative_track

    model = ArmModel(profile)
    rows: list[tuple[F64, F64, F64, int, str, float, float, int]] = []
    report = SettleReport(fixed_s=settle_s)
    settled: list[float] = []
    servo_s: list[float] = []
    hold_s: list[float] = []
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
        ts_servo, q_servo = servo_track(log.states)
        measured = [m for m in measurements_from_track(samples, t, p, None, settle_s=settle_s or 0.0) if len(m.t_s)]
        noise = track_noise([m.p_u_m for m in measured])
        for m in measured:
            s = m.sample
            c = s.commanded
            qm = model.config_to_motors(c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad)
            pts = m.p_u_m
            hold_s.append(s.t_end_s - s.t_start_s)
            if settle_s is None:
                name = f"{Path(path).name} tilt {s.tilt_deg:g} ext {s.extension_mm:g} {s.point_id} repeat {s.repeat}"
                arrived = servo_arrival(ts_servo, q_servo, qm, s.t_start_s, s.t_end_s)
                after = m.t_s >= s.t_start_s + (0.0 if arrived is None or math.isnan(arrived) else arrived)
                if arrived is None or after.sum() < SETTLE_MIN_SAMPLES:
                    report.dropped_servo.append(name)
                    continue
                rest = settle_time(m.t_s[after], pts[after], noise, s.t_start_s)
                if rest is None:
                    report.dropped_tip.append(name)
                    continue
                settled.append(rest)
                servo_s.append(arrived)
                pts = pts[m.t_s >= s.t_start_s + rest]
            rows.append(
                (
                    qm,
                    pts.mean(axis=0),
                    np.asarray(s.model_tip_position_u_m, dtype=float),
                    s.slice,
                    s.point_id,
                    s.tilt_deg,
                    s.extension_mm,
                    s.repeat,
                )
            )
    report.servo_s = np.array(servo_s, dtype=float)
    if not rows:
        if report.dropped:
            raise UserError(
                f"no held sample point settled: {report.summary()}. A hold needs {SETTLE_MIN_SAMPLES} tip samples at "
                "rest after its servos reach their goals; --settle-s 0 takes every sample of every hold"
            )
        raise UserError("no held sample point has measurements")
    report.settle_s = np.array(settled, dtype=float)
    report.hold_s = float(np.median(hold_s)) if hold_s else 0.0
    return BenchData(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]),
        [r[4] for r in rows],
        np.array([r[5] for r in rows], dtype=float),
        np.array([r[6] for r in rows], dtype=float),
        np.array([r[7] for r in rows]),
        settle=report,
    )


EXP1_CASES: tuple[tuple[float, float], ...] = ((0, 0), (0, 75), (30, 0), (30, 75), (90, 0), (90, 75))
"""The paper's Exp 1 tilt/extension cases (deg, mm)."""


def synthesize_exp1(
    truth: PhysicalArm,
    model: ArmModel,
    *,
    cases: Sequence[tuple[float, float]] = EXP1_CASES,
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
    """PhysicalArm(profile) with the free parameters as a vector z (display units / resolution):
    deltas z·res, the stiffnesses base·exp(z·res) (positive), friction base + z·res; ``lo``/``hi``
    the bounds of z from the profile's tolerances."""

    def __init__(self, profile: HardwareProfile, free: Sequence[str]) -> None:
        unknown = [n for n in free if n not in PARAMS]
        if unknown:
            raise UserError(f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(PARAMS)}")
        self.profile = profile
        self.free = list(free)
        self.specs = [PARAMS[n] for n in self.free]
        self.base_mech = mechanics_from_sim(profile.sim_arm)
        self.bounds = parameter_bounds(profile)
        self.lo = np.array([self.z_of(n, self.bounds[n][0]) for n in self.free])
        self.hi = np.array([self.z_of(n, self.bounds[n][1]) for n in self.free])
        if (self.lo > 0).any() or (self.hi < 0).any():
            bad = [n for n, a, b in zip(self.free, self.lo, self.hi, strict=True) if a > 0 or b < 0]
            raise UserError(
                f"the profile's start value of {', '.join(bad)} is outside its tolerances "
                f"({', '.join(f'{n} in [{self.bounds[n][0]:g}, {self.bounds[n][1]:g}]' for n in bad)})"
            )

    def _base_value(self, name: str) -> float:
        if name == "backbone_ei_n_mm2":
            return self.base_mech.ei * 1e6
        if name == "tendon_ea_n":
            return self.base_mech.tendon_ea
        if name == "friction_coefficient":
            return self.base_mech.friction
        return 0.0

    def z_of(self, name: str, value: float) -> float:
        """z of a display value of parameter ``name``."""
        spec = PARAMS[name]
        if spec.log:
            return math.log(value / self._base_value(name)) / spec.resolution
        return (value - self._base_value(name)) / spec.resolution

    def values(self, z: F64) -> dict[str, float]:
        """Display values (deltas, or absolute for the stiffnesses and friction)."""
        out = {}
        for spec, zi in zip(self.specs, z, strict=True):
            d = float(zi) * spec.resolution
            base = self._base_value(spec.name)
            out[spec.name] = base * math.exp(d) if spec.log else base + d
        return out

    def arm(self, z: F64) -> PhysicalArm:
        v = self.values(z)
        si = {n: v[n] * PARAMS[n].to_si for n in v}
        mech = replace(
            self.base_mech,
            ei=si.get("backbone_ei_n_mm2", self.base_mech.ei * 1e6) * 1e-6,
            tendon_ea=si.get("tendon_ea_n", self.base_mech.tendon_ea),
            friction=si.get("friction_coefficient", self.base_mech.friction),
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
        rigid-chain parameters move only the chain. Differences of 1e-3 resolution, forward
        (backward at an upper bound, so every evaluation stays within the bounds)."""
        from tiltx_mission.kinematics.physical import chain, residual_jacobian

        arm0 = self.arm(z)
        prob0, _, _, _ = arm0.problem(q)
        u = state.curvature
        _, jac_u = residual_jacobian(prob0, u)
        lu = np.linalg.inv(jac_u) if len(self.specs) > 2 else None
        base = state.tip_u.reshape(-1)
        cols = []
        for i, spec in enumerate(self.specs):
            step = -1e-3 if z[i] + 1e-3 > self.hi[i] else 1e-3
            dz = np.zeros_like(z)
            dz[i] = step
            arm = self.arm(z + dz)
            if spec.rigid:
                u1 = u
            else:
                prob, _, _, _ = arm.problem(q)
                r = prob.residual(u).reshape(len(q), -1)
                du = (lu @ -r[..., None])[..., 0] if lu is not None else np.linalg.solve(jac_u, -r[..., None])[..., 0]
                u1 = u + du.reshape(u.shape)
            p, rr, _, _ = chain(u1, arm.length / arm.mech.links)
            alpha, beta = arm._true_axes(q)
            tip, _ = arm.to_u(p[:, -1], rr[:, -1], alpha, beta)
            cols.append((tip.reshape(-1) - base) / step)
        return np.stack(cols, axis=1)


# ---------------------------------------------------------------------------- identifiability
def sigmas_z(jtj: F64, s2: float, keep: Sequence[int]) -> F64:
    """1-σ of the parameters ``keep`` (z units) from the normal matrix JᵀJ restricted to them;
    inf for a parameter with weight on a direction the data do not constrain."""
    k = list(keep)
    if not k:
        return np.zeros(0)
    sub = jtj[np.ix_(k, k)]
    w, v = np.linalg.eigh(sub)
    floor = max(float(w.max()), 1e-300) * 1e-13
    good = w > floor
    var = s2 * (v[:, good] ** 2 / w[good]).sum(axis=1)
    null = (v[:, ~good] ** 2).sum(axis=1)
    out: F64 = np.where(null > 1e-6, np.inf, np.sqrt(np.maximum(var, 0.0)))
    return out


def smallest_fix(jtj: F64, s2: float, candidates: Sequence[int], *, exhaustive: int = 3) -> list[int]:
    """The smallest set of ``candidates`` whose fixing leaves every other candidate identified
    (1-σ ≤ its resolution, i.e. ≤ 1 in z): every set of one, two, three (among sets of the same
    size, the one whose members are themselves unidentified first, then the smallest largest
    remaining 1-σ); beyond, greedily the parameter whose fixing lowers the largest 1-σ most."""
    cand = list(candidates)
    sig = sigmas_z(jtj, s2, cand)
    if (sig <= 1.0).all():
        return []
    bad = {c for c, s_ in zip(cand, sig, strict=True) if s_ > 1.0}
    for k in range(1, min(exhaustive, len(cand) - 1) + 1):
        best: tuple[tuple[int, float], tuple[int, ...]] | None = None
        for fixed in itertools.combinations(cand, k):
            keep = [c for c in cand if c not in fixed]
            s_ = sigmas_z(jtj, s2, keep)
            if (s_ <= 1.0).all():
                score = (-len(bad.intersection(fixed)), float(s_.max()))
                if best is None or score < best[0]:
                    best = (score, fixed)
        if best is not None:
            return list(best[1])
    fixed_: list[int] = []
    keep = list(cand)
    while len(keep) > 1:
        s_ = sigmas_z(jtj, s2, keep)
        if (s_ <= 1.0).all():
            return fixed_
        scores = []
        for c in keep:
            rest = sigmas_z(jtj, s2, [k for k in keep if k != c])
            scores.append((float(rest.max()), -float(s_[keep.index(c)]), c))
        c = min(scores)[2]
        fixed_.append(c)
        keep.remove(c)
    return fixed_


@dataclass
class DataSuggestion:
    """An Exp 1 case (tilt, extension, slices) whose holds would identify the parameters."""

    tilt_deg: float
    extension_mm: float
    slices: tuple[int, ...]
    holds: int
    repeats: int
    sigma: dict[str, float]
    """1-σ (display units) of the parameters that were not identified, with the added holds"""

    def text(self) -> str:
        sl = f"slice {self.slices[0]}" if len(self.slices) == 1 else f"slices {self.slices[0]}-{self.slices[-1]}"
        sig = ", ".join(f"{n} ±{v:.3g} {PARAMS[n].unit}".rstrip() for n, v in self.sigma.items())
        rep = "one repeat" if self.repeats == 1 else f"{self.repeats} repeats"
        return (
            f"tilt {self.tilt_deg:g} deg, extension {self.extension_mm:g} mm, {sl}: {self.holds} holds ({rep}) -> {sig}"
        )


def _candidate_cases(profile: HardwareProfile) -> list[tuple[float, float]]:
    g = profile.geometry
    tilts = sorted({min(max(a, g.tilt_min_deg), g.tilt_max_deg) for a in (0.0, 30.0, 60.0, 90.0)})
    exts = sorted({g.extension_min_mm, 0.5 * (g.extension_min_mm + g.extension_max_mm), g.extension_max_mm})
    return [(a, b) for a in tilts for b in exts]


def data_suggestions(
    model: CalibModel,
    z: F64,
    jtj: F64,
    s2: float,
    candidates: Sequence[int],
    targets: Sequence[int],
    *,
    max_repeats: int = 6,
    keep: int = 3,
) -> list[DataSuggestion]:
    """Which added Exp 1 holds would identify every parameter of ``candidates`` (all of the
    ``targets`` among them to their resolution): for each tilt (0/30/60/90° within the limits) and
    extension (min, mid, max) the sample grid's Jacobian at ``z``, whole (slices 1-4) and slice by
    slice, added 1..``max_repeats`` times to JᵀJ; the fewest holds first (``keep`` of them,
    distinct cases)."""
    from tiltx_mission.kinematics.grid import sample_grid

    arm_model = ArmModel(model.profile)
    cand = list(candidates)
    found: list[DataSuggestion] = []
    for tilt, ext in _candidate_cases(model.profile):
        try:
            grid = sample_grid(arm_model, math.radians(tilt), ext * 1e-3)
        except Exception:  # outside the profile's limits: not a case to suggest
            continue
        q = np.array([s.motors_rad for s in grid])
        sl = np.array([s.slice for s in grid])
        _, st = model.predict(z, q)
        if not st.converged.all():
            continue
        jc = model.jacobian(z, q, st).reshape(len(q), 3, -1)
        subsets = [tuple(sorted(set(sl.tolist())))] + [(k,) for k in sorted(set(sl.tolist()))]
        best: DataSuggestion | None = None
        for sub in subsets:
            rows = jc[np.isin(sl, sub)].reshape(-1, jc.shape[-1])
            info = rows.T @ rows
            for n in range(1, max_repeats + 1):
                sig = sigmas_z(jtj + n * info, s2, cand)
                if (sig <= 1.0).all():
                    holds = n * int(np.isin(sl, sub).sum())
                    if best is None or holds < best.holds:
                        sd = {model.free[t]: float(sig[cand.index(t)]) * _display_scale(model, z, t) for t in targets}
                        best = DataSuggestion(tilt, ext, sub, holds, n, sd)
                    break
        if best is not None:
            found.append(best)
    found.sort(key=lambda d: (d.holds, max(d.sigma.values(), default=0.0)))
    return found[:keep]


def _display_scale(model: CalibModel, z: F64, i: int) -> float:
    """Display units per z unit of parameter i at z (the stiffnesses: relative → absolute)."""
    spec = model.specs[i]
    if spec.log:
        return model.values(z)[spec.name] * spec.resolution
    return spec.resolution


@dataclass
class Assessment:
    """What the data say of each parameter at z: status, 1-σ (display units; None unless
    identified), correlation (NaN for a parameter at a bound), the smallest set to fix."""

    status: dict[str, str]
    sigma: dict[str, float | None]
    sigma_z: F64
    correlation: F64
    fix: list[str]
    jtj: F64
    s2: float
    free_idx: list[int]

    @property
    def not_identified(self) -> list[str]:
        return [n for n, s in self.status.items() if s == NOT_IDENTIFIED]


def assess(model: CalibModel, z: F64, jac_z: F64, s2: float, at_bound: NDArray[np.bool_]) -> Assessment:
    """Status and uncertainty of every parameter: the covariance s² (JᵀJ)⁻¹ over the parameters
    not at a bound (those are held: no ± value)."""
    p = len(model.free)
    jtj = jac_z.T @ jac_z
    free_idx = [i for i in range(p) if not at_bound[i]]
    sig_f = sigmas_z(jtj, s2, free_idx)
    sig = np.full(p, np.nan)
    sig[free_idx] = sig_f
    corr = np.full((p, p), np.nan)
    if free_idx:
        sub = jtj[np.ix_(free_idx, free_idx)]
        cov = np.linalg.pinv(sub, rcond=1e-13, hermitian=True)
        d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        corr[np.ix_(free_idx, free_idx)] = np.clip(cov / np.outer(d, d), -1.0, 1.0)
    status: dict[str, str] = {}
    sigma: dict[str, float | None] = {}
    for i, name in enumerate(model.free):
        if at_bound[i]:
            status[name], sigma[name] = AT_BOUND, None
        elif not sig[i] <= 1.0:
            status[name], sigma[name] = NOT_IDENTIFIED, None
        else:
            status[name], sigma[name] = IDENTIFIED, float(sig[i]) * _display_scale(model, z, i)
    fix = (
        [model.free[i] for i in smallest_fix(jtj, s2, free_idx)]
        if any(s == NOT_IDENTIFIED for s in status.values())
        else []
    )
    return Assessment(status, sigma, sig, corr, fix, jtj, s2, free_idx)


def _why(model: CalibModel, z: F64, a: Assessment, i: int) -> str:
    """One line: why parameter i is not identified, and what it cannot be told apart from."""
    name = model.free[i]
    spec = model.specs[i]
    others = [j for j in a.free_idx if j != i and np.isfinite(a.correlation[i, j])]
    partner = max(others, key=lambda j: abs(a.correlation[i, j])) if others else None
    with_ = (
        f"; it cannot be told apart from {model.free[partner]} (correlation {a.correlation[i, partner]:+.3f})"
        if partner is not None
        else ""
    )
    if a.jtj[i, i] <= 1e-24 * max(float(np.diag(a.jtj).max()), 1e-300):
        return f"{name}: the data do not depend on it"
    if not np.isfinite(a.sigma_z[i]):
        return f"{name}: not determined at all (rank-deficient Jacobian){with_}"
    scale = _display_scale(model, z, i)
    need = spec.resolution * (scale / spec.resolution if spec.log else 1.0)
    unit = f" {spec.unit}" if spec.unit else ""
    return f"{name}: uncertainty ±{a.sigma_z[i] * scale:.3g}{unit} above the {need:.3g}{unit} needed{with_}"


def refusal(model: CalibModel, z: F64, a: Assessment, where: str, holds: int = 0) -> NotIdentifiable:
    """The :class:`NotIdentifiable` for an assessment with unidentified parameters: each one and
    why, the smallest set to fix, and the data that would identify them (an added Exp 1 case, or,
    when none does, the logged ``holds`` repeated: σ falls as 1/√n)."""
    bad = a.not_identified
    lines = [_why(model, z, a, model.free.index(n)) for n in bad]
    targets = [model.free.index(n) for n in bad]
    sugg = data_suggestions(model, z, a.jtj, a.s2, a.free_idx, targets)
    msg = f"the data cannot identify {', '.join(bad)} ({where}):\n  " + "\n  ".join(lines)
    if a.fix:
        msg += (
            f"\nfix the fewest: {', '.join(a.fix)} (measure {'it' if len(a.fix) == 1 else 'them'} on the build and "
            f"set the profile, then --fix {','.join(a.fix)}): the others are then identified"
        )
    texts = [s.text() for s in sugg]
    if not sugg and holds:
        worst = float(np.max(a.sigma_z[targets])) if targets else math.inf
        if math.isfinite(worst):
            k = max(1, math.ceil(worst**2 - 1.0 + 1e-9))
            texts.append(
                f"the logged holds repeated {k} more time(s) ({k * holds} holds, the same cases): "
                f"no added Exp 1 case (tilts 0-90 deg, extensions min/mid/max, up to 6 repeats) identifies them alone"
            )
    if texts:
        msg += "\nor add holds that identify them all, e.g.:\n  " + "\n  ".join(texts)
    else:
        msg += "\nno added Exp 1 case (tilts 0-90 deg, extensions min/mid/max, up to 6 repeats) identifies them all"
    return NotIdentifiable(msg, bad, a.fix, texts)


# ---------------------------------------------------------------------------- fit
@dataclass
class FitResult:
    free: list[str]
    z: F64
    values: dict[str, float]
    sigma: dict[str, float | None]
    """1-σ in display units; None for a parameter at a bound or not identified"""
    status: dict[str, str]
    """identified, at bound, not identified"""
    correlation: F64
    rms_m: float
    iterations: int
    seconds: float
    model: CalibModel
    converged: bool = True
    stop_reason: str = ""
    max_iter: int = DEFAULT_MAX_ITER
    fix: list[str] = field(default_factory=list)
    """the smallest set to fix for the others to be identified (empty if all are)"""
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)

    def strongest_correlations(self, k: int = 5) -> list[tuple[str, str, float]]:
        p = len(self.free)
        pairs = [
            (self.free[i], self.free[j], float(self.correlation[i, j]))
            for i in range(p)
            for j in range(i + 1, p)
            if np.isfinite(self.correlation[i, j])
        ]
        pairs.sort(key=lambda t: -abs(t[2]))
        return pairs[:k]

    def describe(self, name: str) -> str:
        """``+5.30 ± 0.62 mm (true - nominal)``, ``0.000 at bound [0, 1]``, ``... not identified``."""
        spec = PARAMS[name]
        v = self.values[name]
        kind = " (true - nominal)" if spec.delta else ""
        unit = f" {spec.unit}" if spec.unit else ""
        num = f"{v:+.4g}" if spec.delta else f"{v:.4g}"
        st = self.status[name]
        if st == IDENTIFIED:
            return f"{num} ± {self.sigma[name]:.2g}{unit}{kind}"
        if st == AT_BOUND:
            lo, hi = self.bounds[name]
            return f"{num}{unit}{kind} at bound (tolerance [{lo:g}, {hi:g}])"
        return f"{num}{unit}{kind} not identified"


def fit(
    data: BenchData,
    profile: HardwareProfile,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    noise_m: float = 0.5e-3,
    max_iter: int = DEFAULT_MAX_ITER,
    progress: Progress | None = None,
    check: bool = True,
    z0: F64 | None = None,
) -> FitResult:
    """Levenberg–Marquardt fit of the free parameters to the measured tips, within the profile's
    tolerances. ``check``: refuse (:class:`NotIdentifiable`) before fitting and at the solution
    when a parameter is not identified; without, the result says which are not."""
    t0 = time.perf_counter()
    say = progress or (lambda _s: None)
    model = CalibModel(profile, free)
    p = len(model.free)
    lo, hi = model.lo, model.hi
    z = np.zeros(p) if z0 is None else np.clip(z0, lo, hi)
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
    if not np.isfinite(tip).all():
        raise UserError("the physical model's statics do not converge at the profile's start values")
    r = y - tip
    cost = float(r @ r)
    jac = jacobian(z, st)
    if check:
        a0 = assess(model, z, jac, noise_m**2, np.zeros(p, dtype=bool))
        if a0.not_identified:
            raise refusal(model, z, a0, f"before fitting, assuming a noise of {noise_m * 1e3:g} mm", len(data))
    lam = 1e-3
    it = 0
    converged = False
    reason = ""
    eps = 1e-9
    for it in range(1, max_iter + 1):
        jtj = jac.T @ jac
        g = jac.T @ r  # cost falls along +g
        held = ((z <= lo + eps) & (g < 0)) | ((z >= hi - eps) & (g > 0))
        fr = np.flatnonzero(~held)
        improved = False
        for _ in range(12):
            dz = np.zeros(p)
            if len(fr):
                sub = jtj[np.ix_(fr, fr)]
                a = sub + lam * np.diag(np.maximum(np.diag(sub), 1e-12))
                dz[fr] = np.linalg.solve(a, g[fr])
            zt = np.clip(z + dz, lo, hi)
            tip_t, st_t = predict(zt, guess=st.curvature)
            rt = y - tip_t
            ct = float(rt @ rt)
            if ct < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            converged, reason = True, "no step lowers the cost further"
            break
        rel = (cost - ct) / max(cost, 1e-300)
        step = float(np.abs(zt - z).max())
        z, st, r, cost = zt, st_t, rt, ct
        lam = max(lam / 10.0, 1e-9)
        rms = math.sqrt(cost / len(data))
        say(f"  iteration {it}: rms tip error {rms * 1e3:.3f} mm")
        jac = jacobian(z, st)
        if rel < FTOL:
            converged, reason = True, f"the cost fell by less than {FTOL:g} of it"
            break
        if step < XTOL:
            converged, reason = True, f"no parameter moved by more than {XTOL:g} of its resolution"
            break
    if not converged:
        reason = f"stopped at the iteration cap ({max_iter} iterations, --max-iter)"
    m = len(y)
    at_bound = (z <= lo + eps) | (z >= hi - eps)
    s2 = cost / max(m - int((~at_bound).sum()), 1)
    a = assess(model, z, jac, s2, at_bound)
    if check and a.not_identified:
        raise refusal(model, z, a, "at the solution", len(data))
    return FitResult(
        model.free,
        z,
        model.values(z),
        a.sigma,
        a.status,
        a.correlation,
        math.sqrt(cost / len(data)),
        it,
        time.perf_counter() - t0,
        model,
        converged=converged,
        stop_reason=reason,
        max_iter=max_iter,
        fix=a.fix,
        bounds={n: model.bounds[n] for n in model.free},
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
    def unconverged(self) -> int:
        """Folds whose fit stopped at the iteration cap."""
        return sum(not f.converged for f in self.folds)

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
    max_iter: int = DEFAULT_MAX_ITER,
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
        res = fit(data.take(train), profile, free, progress=say, check=False, max_iter=max_iter)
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
            "friction_coefficient": v.get("friction_coefficient", profile.sim_arm.friction_coefficient),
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


def profile_header(
    result: FitResult, logs: Sequence[str | Path], validation: Validation | None = None, holdout: str = ""
) -> str:
    """The comment lines of a calibrated profile: where it comes from, the fit (rms, iterations,
    converged or not), each parameter's value with its 1-σ (or at bound / not identified), the
    parameters left at the profile's values, and the held-out error."""
    lines = [f"Calibrated by tiltx-mission calibrate from {', '.join(str(p) for p in logs)}"]
    conv = "converged" if result.converged else "NOT CONVERGED (written with --accept-unconverged)"
    lines.append(
        f"fit: rms tip error {result.rms_m * 1e3:.3f} mm, {result.iterations} iterations, {conv}: {result.stop_reason}"
    )
    lines.append("identified parameters (value, 1-sigma):")
    for n in result.free:
        lines.append(f"  {n}: {result.describe(n)}")
    fixed = [n for n in PARAMS if n not in result.free]
    if fixed:
        lines.append(f"kept at the start profile's values (not fitted): {', '.join(fixed)}")
    if result.fix:
        lines.append(f"not identified; the fewest to fix for the others to be: {', '.join(result.fix)}")
    if validation is not None:
        lines.append(
            f"held-out ({holdout}) tip error: {validation.before_mm:.2f} mm (constant curvature) -> "
            f"{validation.after_mm:.2f} mm (calibrated)"
        )
    return "\n".join(lines)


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
    "AT_BOUND",
    "DEFAULT_FREE",
    "DEFAULT_MAX_ITER",
    "EXP1_CASES",
    "IDENTIFIED",
    "NOT_IDENTIFIED",
    "PARAMS",
    "Assessment",
    "BenchData",
    "CalibModel",
    "DataSuggestion",
    "FitResult",
    "Mechanics",
    "NotConverged",
    "NotIdentifiable",
    "SettleReport",
    "SliceRow",
    "Validation",
    "assess",
    "calibrated_profile",
    "cross_validate",
    "data_suggestions",
    "fit",
    "load_bench_logs",
    "parameter_bounds",
    "profile_header",
    "settle_time",
    "sigmas_z",
    "smallest_fix",
    "synthesize_exp1",
    "write_profile",
]
