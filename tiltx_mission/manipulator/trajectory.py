"""Trajectories in configuration space: a geometric path q(s), s ∈ [0, 1], and a timing law s(t).

Conventions (used by everything in :mod:`tiltx_mission.manipulator`):

* A configuration is the 4-vector ``q = (tilt_rad, extension_m, kappa_per_m, phi_rad)`` — the
  paper's configuration space with the section length ℓ = L fixed. Index constants ``TILT``,
  ``EXT``, ``KAPPA``, ``PHI``.
* Every move is a **path** (``q(s)`` with ``q(0)`` = start and ``q(1)`` = goal, exactly) times a
  **timing law** ``s(t)``: a 1-D profile of piecewise-constant acceleration (trapezoid, or triangle
  when the path is short), so all four axes start, move and stop together (synchronised) and the
  progress ``s`` never goes backwards.
* The timing law's speed and acceleration bounds are derived from the per-axis limits so that no
  axis exceeds them: for a path with ``|q_i'(s)| ≤ D1_i`` and ``|q_i''(s)| ≤ D2_i``,
  ``|q̇_i| = |q_i'| ṡ ≤ D1_i v_s`` and ``|q̈_i| ≤ D1_i a_s + D2_i v_s²``; :func:`time_limits`
  chooses ``v_s`` and ``a_s`` that keep both within ``v_i`` and ``a_i``.
* Times are seconds of the controller's clock (simulated time under ``--time-scale``).

Pausing is a replan of the timing law, not of the path: :meth:`Trajectory.pause` brakes at the
acceleration bound to a stop on the same path, :meth:`Trajectory.resume` starts a new trapezoid
from wherever it is (at rest or still braking) to ``s = 1``.

Paths (:class:`Path`, an abstract interface: ``at``, ``derivative``, the ends and the
derivative bounds):

* :class:`LinePath` — a straight line in configuration space (``move_to``, ``tilt``, ``bend``...).
* :class:`SampledPath` — any path given by a function of s (the Cartesian line of ``insert``,
  where each sample is an inverse-kinematics solution); its derivative bounds are estimated from a
  dense grid of samples, with a safety margin.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from tiltx_mission.profile import HardwareProfile

TILT, EXT, KAPPA, PHI = 0, 1, 2, 3
AXES: tuple[str, ...] = ("tilt", "extension", "curvature", "phi")

_EPS_S = 1e-12
_EPS_MOVE = 1e-12  # path derivative below which an axis counts as not moving


@dataclass(frozen=True)
class AxisLimits:
    """Speed and acceleration bounds of the four configuration axes (SI: rad, m, 1/m, rad per s / s²)."""

    velocity: tuple[float, float, float, float]
    acceleration: tuple[float, float, float, float]

    @classmethod
    def from_profile(cls, profile: HardwareProfile, speed_factor: float = 1.0) -> AxisLimits:
        """The profile's limits, both speed and acceleration multiplied by ``speed_factor``."""
        if not speed_factor > 0:
            raise ValueError(f"speed_factor must be positive (got {speed_factor})")
        lim = profile.limits
        v = (
            math.radians(lim.tilt_speed_deg_s),
            lim.extension_speed_mm_s / 1000.0,
            lim.curvature_rate_per_m_s,
            math.radians(lim.phi_rate_deg_s),
        )
        a = (
            math.radians(lim.tilt_accel_deg_s2),
            lim.extension_accel_mm_s2 / 1000.0,
            lim.curvature_accel_per_m_s2,
            math.radians(lim.phi_accel_deg_s2),
        )
        f = float(speed_factor)
        return cls(
            velocity=(v[0] * f, v[1] * f, v[2] * f, v[3] * f),
            acceleration=(a[0] * f, a[1] * f, a[2] * f, a[3] * f),
        )

    @property
    def v(self) -> np.ndarray:
        return np.asarray(self.velocity, dtype=float)

    @property
    def a(self) -> np.ndarray:
        return np.asarray(self.acceleration, dtype=float)


# --------------------------------------------------------------------------------------------
# Timing law: piecewise-constant acceleration in s.


@dataclass(frozen=True)
class _Piece:
    t0: float
    s0: float
    v0: float
    acc: float
    dt: float  # duration (the last piece of a law is held forever after)


@dataclass
class TimingLaw:
    """s(t) as pieces of constant acceleration; before the first piece s = s_start, after the
    last one s stays where the last piece ended (with zero speed when the law ends at rest).
    ``s_final``, when given, pins the value from the end on to an exact number (no rounding at
    the goal)."""

    pieces: list[_Piece]
    s_final: float | None = None

    @property
    def t_start(self) -> float:
        return self.pieces[0].t0

    @property
    def t_end(self) -> float:
        last = self.pieces[-1]
        return last.t0 + last.dt

    def sample(self, t: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at time t."""
        if self.s_final is not None and t >= self.t_end:
            return self.s_final, 0.0, 0.0
        first = self.pieces[0]
        if t <= first.t0:
            return first.s0, first.v0, 0.0
        for p in self.pieces:
            if t < p.t0 + p.dt:
                tau = t - p.t0
                return p.s0 + p.v0 * tau + 0.5 * p.acc * tau * tau, p.v0 + p.acc * tau, p.acc
        last = self.pieces[-1]
        s, v = _piece_end(last)
        return s, v, 0.0

    @property
    def s_end(self) -> float:
        if self.s_final is not None:
            return self.s_final
        return _piece_end(self.pieces[-1])[0]


def _piece_end(p: _Piece) -> tuple[float, float]:
    return p.s0 + p.v0 * p.dt + 0.5 * p.acc * p.dt * p.dt, p.v0 + p.acc * p.dt


def trapezoid(t0: float, s0: float, v0: float, s1: float, vmax: float, amax: float) -> TimingLaw:
    """Fastest s(t) from (s0, v0) to s1 at rest, |ṡ| ≤ vmax, |s̈| ≤ amax; requires s1 ≥ s0,
    0 ≤ v0 ≤ vmax and a stopping distance v0²/2amax ≤ s1 - s0 (small excess is absorbed by a
    harder final deceleration, at most the rounding error). Ends exactly at s1."""
    if not (vmax > 0 and amax > 0):
        raise ValueError("vmax and amax must be positive")
    d = s1 - s0
    v0 = min(max(v0, 0.0), vmax)
    if d <= _EPS_S:
        # at the goal (to rounding): stay there
        return TimingLaw([_Piece(t0, s1, 0.0, 0.0, 0.0)], s1)
    stop = v0 * v0 / (2 * amax)
    if stop >= d:
        # only braking fits (rounding-level excess): decelerate exactly onto s1
        dt = 2 * d / v0
        return TimingLaw([_Piece(t0, s0, v0, -v0 / dt, dt)], s1)
    # peak speed of an accelerate/decelerate triangle
    vpeak = math.sqrt(amax * d + 0.5 * v0 * v0)
    pieces: list[_Piece] = []
    t = t0
    s = s0
    if vpeak <= vmax:
        t_acc = (vpeak - v0) / amax
        t_dec = vpeak / amax
        pieces.append(_Piece(t, s, v0, amax, t_acc))
        s, _ = _piece_end(pieces[-1])
        t += t_acc
        pieces.append(_Piece(t, s, vpeak, -amax, t_dec))
    else:
        t_acc = (vmax - v0) / amax
        t_dec = vmax / amax
        d_acc = (vmax * vmax - v0 * v0) / (2 * amax)
        d_dec = vmax * vmax / (2 * amax)
        t_cruise = (d - d_acc - d_dec) / vmax
        pieces.append(_Piece(t, s, v0, amax, t_acc))
        t += t_acc
        s, _ = _piece_end(pieces[-1])
        pieces.append(_Piece(t, s, vmax, 0.0, t_cruise))
        t += t_cruise
        s, _ = _piece_end(pieces[-1])
        pieces.append(_Piece(t, s, vmax, -amax, t_dec))
    # land exactly on s1: the last piece's end is s1 up to rounding; re-anchor it there
    last = pieces[-1]
    s_last_start = s1 - (last.v0 * last.dt + 0.5 * last.acc * last.dt * last.dt)
    pieces[-1] = _Piece(last.t0, s_last_start, last.v0, last.acc, last.dt)
    return TimingLaw(pieces, s1)


def brake(t0: float, s0: float, v0: float, amax: float) -> TimingLaw:
    """Decelerate from (s0, v0 ≥ 0) to rest at amax."""
    if v0 <= 0:
        return TimingLaw([_Piece(t0, s0, 0.0, 0.0, 0.0)])
    return TimingLaw([_Piece(t0, s0, v0, -amax, v0 / amax)])


# --------------------------------------------------------------------------------------------
# Paths.


class Path(ABC):
    """A geometric path q(s), s ∈ [0, 1], with derivative bounds D1 = max|q'| and D2 = max|q''|
    (the interface: :class:`LinePath` and :class:`SampledPath` implement it)."""

    start: np.ndarray
    goal: np.ndarray
    d1: np.ndarray
    d2: np.ndarray

    @abstractmethod
    def at(self, s: float) -> np.ndarray:
        """q(s); exactly ``start`` at s ≤ 0 and ``goal`` at s ≥ 1."""

    @abstractmethod
    def derivative(self, s: float) -> np.ndarray:
        """q'(s)."""

    def prefetch(self, ss: Sequence[float]) -> None:  # noqa: B027 - a hook; most paths need none
        """The points ``ss`` will be asked for next (a batch of ticks): a path whose points cost
        a solve each may compute them in one call. Nothing to do here."""


class LinePath(Path):
    """A straight line in configuration space from ``start`` to ``goal``."""

    def __init__(self, start: Sequence[float] | np.ndarray, goal: Sequence[float] | np.ndarray) -> None:
        self.start = np.asarray(start, dtype=float).copy()
        self.goal = np.asarray(goal, dtype=float).copy()
        if self.start.shape != (4,) or self.goal.shape != (4,):
            raise ValueError("configurations are 4-vectors (tilt, extension, kappa, phi)")
        self.delta = self.goal - self.start
        self.d1 = np.abs(self.delta)
        self.d2 = np.zeros(4)

    def at(self, s: float) -> np.ndarray:
        if s >= 1.0:
            return self.goal.copy()
        if s <= 0.0:
            return self.start.copy()
        return self.start + s * self.delta

    def derivative(self, s: float) -> np.ndarray:
        return self.delta.copy()


class SampledPath(Path):
    """A path given by a function ``f(s) -> q`` (e.g. IK of a point on a Cartesian line).

    The derivative bounds come from central differences on ``n`` intervals, times ``margin``
    (the path is assumed smooth at that scale; the controller checks every streamed
    configuration against the limits anyway). ``f`` is evaluated at every sample, so the
    streamed configurations are exact solutions, not interpolations; ``f(1)`` is the goal.
    ``f_batch(ss) -> (len(ss), 4)``, when given, computes the grid in one call (it must agree
    with ``f``)."""

    def __init__(
        self,
        f: Callable[[float], np.ndarray],
        n: int = 200,
        margin: float = 1.25,
        f_batch: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.f = f
        self._f_batch = f_batch
        self._ahead: dict[float, np.ndarray] = {}
        self._last: tuple[float, np.ndarray] | None = None
        """the last point solved and its solution: a move at rest on the path (braked, paused,
        holding for its rest) asks for the same point every tick"""
        grid = np.linspace(0.0, 1.0, n + 1)
        if f_batch is not None:
            qs = np.asarray(f_batch(grid), dtype=float)
        else:
            qs = np.array([np.asarray(f(float(s)), dtype=float) for s in grid])
        if qs.shape != (n + 1, 4):
            raise ValueError("a path function returns 4-vectors (tilt, extension, kappa, phi)")
        self.grid_q = qs
        self.start = qs[0].copy()
        self.goal = qs[-1].copy()
        h = 1.0 / n
        d1 = np.abs(np.diff(qs, axis=0)) / h
        d2 = np.abs(np.diff(qs, 2, axis=0)) / (h * h) if n >= 2 else np.zeros((1, 4))
        self.d1 = d1.max(axis=0) * margin
        self.d2 = d2.max(axis=0) * margin

    def at(self, s: float) -> np.ndarray:
        if s >= 1.0:
            return self.goal.copy()
        if s <= 0.0:
            return self.start.copy()
        if self._last is not None and self._last[0] == s:
            return self._last[1].copy()
        q = self._ahead.pop(s, None)
        if q is None:
            q = np.asarray(self.f(s), dtype=float)
        self._last = (s, q.copy())
        return q

    def prefetch(self, ss: Sequence[float]) -> None:
        """Solve the points ``ss`` (strictly inside the path) in one ``f_batch`` call and keep
        them until :meth:`at` asks for exactly those ``s``: a batch of five servo ticks on an
        IK path is one vectorised solve instead of five (the event loop's largest cost on an
        insertion, docs/pi_budget.md). Each is still ``f_batch``'s exact solution of its point.
        A batch that fails (a point beyond the reach) keeps nothing: :meth:`at` then solves
        point by point and the failure comes at the tick it belongs to."""
        self._ahead = {}
        inner = [float(s) for s in ss if 0.0 < s < 1.0]
        if self._f_batch is None or len(inner) < 2:
            return
        try:
            qs = np.asarray(self._f_batch(np.array(inner)), dtype=float)
        except Exception:  # the tick that meets it reports it
            return
        self._ahead = {s: qs[k].copy() for k, s in enumerate(inner)}

    def derivative(self, s: float, h: float = 1e-4) -> np.ndarray:
        lo, hi = max(0.0, s - h), min(1.0, s + h)
        return (np.asarray(self.f(hi)) - np.asarray(self.f(lo))) / (hi - lo)


@dataclass(frozen=True)
class ExtraBounds:
    """More coordinates that follow the path and have speed/acceleration caps of their own (the
    five motor angles, in the controller): derivative bounds ``d1``, ``d2`` along s and the caps
    ``v``, ``a`` (``inf`` = none), all arrays of one length."""

    d1: np.ndarray
    d2: np.ndarray
    v: np.ndarray
    a: np.ndarray


def time_limits(path: Path, limits: AxisLimits, extra: ExtraBounds | None = None) -> tuple[float, float]:
    """The largest (v_s, a_s) for which ``D1_i v_s ≤ v_i`` and ``D1_i a_s + D2_i v_s² ≤ a_i`` on
    every axis, and on every ``extra`` coordinate (see the module docstring). The curvature term
    ``D2_i v_s²`` may take at most half of an axis' acceleration budget. A path that does not
    move gives (inf, inf)."""
    d1 = np.where(path.d1 > _EPS_MOVE, path.d1, 0.0)
    d2 = np.where(path.d2 > _EPS_MOVE, path.d2, 0.0)
    v, a = limits.v, limits.a
    if extra is not None:
        d1 = np.concatenate([d1, np.where(extra.d1 > _EPS_MOVE, extra.d1, 0.0)])
        d2 = np.concatenate([d2, np.where(extra.d2 > _EPS_MOVE, extra.d2, 0.0)])
        v = np.concatenate([v, extra.v])
        a = np.concatenate([a, extra.a])
    if not ((d1[:4] > 0) | (d2[:4] > 0)).any():
        return math.inf, math.inf
    n = len(d1)
    vs = min((v[i] / d1[i] for i in range(n) if d1[i] > 0), default=math.inf)
    for i in range(n):
        if d2[i] > 0 and math.isfinite(a[i]):
            vs = min(vs, math.sqrt(0.5 * a[i] / d2[i]))
    if not math.isfinite(vs):  # only second derivatives (cannot happen for a real path)
        vs = 1.0
    as_ = min(((a[i] - d2[i] * vs * vs) / d1[i] for i in range(n) if d1[i] > 0), default=math.inf)
    if not math.isfinite(as_) or as_ <= 0:
        as_ = min(a[i] / max(d2[i], 1e-12) for i in range(n))
    return float(vs), float(as_)


# --------------------------------------------------------------------------------------------
# A trajectory: a path and its (re-plannable) timing law.


@dataclass
class Sample:
    t: float
    q: np.ndarray  # configuration
    s: float  # progress 0..1
    s_dot: float
    done: bool  # reached the goal (s = 1, at rest)
    stopped: bool  # at rest (done, or paused and stopped)


@dataclass
class Trajectory:
    """A path timed from ``t0``. ``pause``/``resume`` replan the timing law at a given time."""

    path: Path
    limits: AxisLimits
    t0: float
    extra: ExtraBounds | None = None
    vs: float = field(init=False)
    as_: float = field(init=False)
    law: TimingLaw = field(init=False)
    paused: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.vs, self.as_ = time_limits(self.path, self.limits, self.extra)
        if math.isinf(self.vs):
            self.law = TimingLaw([_Piece(self.t0, 1.0, 0.0, 0.0, 0.0)])
        else:
            self.law = trapezoid(self.t0, 0.0, 0.0, 1.0, self.vs, self.as_)

    @property
    def duration(self) -> float:
        return self.law.t_end - self.t0

    @property
    def t_end(self) -> float:
        return self.law.t_end

    def prefetch(self, ts: Sequence[float]) -> None:
        """The times the next ticks will :meth:`sample` (their path points solved in one go when
        the path can: :meth:`Path.prefetch`); a time past the law's end is its point of rest."""
        ss = dict.fromkeys(min(max(self.law.sample(min(t, self.law.t_end))[0], 0.0), 1.0) for t in ts)
        self.path.prefetch(list(ss))

    def sample(self, t: float) -> Sample:
        s, sd, _ = self.law.sample(t)
        s = min(max(s, 0.0), 1.0)
        at_rest = t >= self.law.t_end
        done = at_rest and not self.paused and self.law.s_end >= 1.0
        q = self.path.goal.copy() if done else self.path.at(s)
        return Sample(t=t, q=q, s=1.0 if done else s, s_dot=0.0 if at_rest else sd, done=done, stopped=at_rest)

    def pause(self, t: float, decel_factor: float = 1.0) -> None:
        """Brake to a stop on the path from time t (at the acceleration bound × decel_factor)."""
        if self.paused:
            return
        s, sd, _ = self.law.sample(t)
        if t >= self.law.t_end:
            sd = 0.0
        self.law = brake(t, s, sd, self.as_ * decel_factor)
        self.paused = True

    def resume(self, t: float) -> None:
        """Continue to the goal from time t (from rest, or from the braking state)."""
        if not self.paused:
            return
        s, sd, _ = self.law.sample(t)
        if t >= self.law.t_end:
            sd = 0.0
        self.law = trapezoid(t, s, sd, 1.0, self.vs, self.as_)
        self.paused = False

    def positions(self, dt: float) -> np.ndarray:
        """Configurations sampled every ``dt`` from t0 to the end (inclusive): for validation."""
        n = max(1, math.ceil(self.duration / dt))
        ts = np.linspace(self.t0, self.t_end, n + 1)
        return np.array([self.sample(float(t)).q for t in ts])


def shortest_phi(phi_from: float, phi_to: float) -> float:
    """``phi_to`` shifted by a multiple of 2π to lie within π of ``phi_from`` (φ is periodic)."""
    return phi_from + (phi_to - phi_from + math.pi) % (2 * math.pi) - math.pi
