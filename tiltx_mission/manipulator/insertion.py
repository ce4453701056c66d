"""Straight-line insertions of the tip: their paths, and what the controller remembers of them.

An insertion moves the tip along a straight line at constant tilt (the tip tangent by default).
On a calibrated profile the line is the calibrated model's (its tip and tangent at the start, its
IK at every knot: :mod:`tiltx_mission.kinematics.insertion`); its path is
:func:`model_line_path` (the knots' configurations, exact solutions on the model, linear between
them, also run backwards from where the arm is on it). When that model cannot follow it, and on
constant curvature, each sample is a closed-form IK solution (:func:`cartesian_line`). The
planner (:class:`~tiltx_mission.manipulator.planning.MovePlanner`) builds these paths.

:class:`Insertions` is what the controller keeps of them, its one owner: the insertions made (an
:class:`Insertion` each, last one last: ``retract``, ``stow`` and the failsafe's
``emergency_retract`` back out of them), the tip frames of the configurations the calibrated
lines started from (the failsafe's retract looks them up: it must not solve statics), and which
model the last insertion followed and why.

:class:`PlannedLine` is a calibrated line the mission plan computed when it was compiled (at
``validate`` time: :mod:`tiltx_mission.mission.plan_calibrated`), with the start, distance and
direction it was planned for; the controller runs it as it is when the arm starts the step there
(:meth:`PlannedLine.matches`), so no statics are solved at run time."""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltx_mission.errors import LimitError
from tiltx_mission.manipulator.trajectory import KAPPA, PHI, SampledPath


@dataclass(frozen=True, eq=False)
class Insertion:
    """An insertion made: the tip from ``start_point_u`` to ``end_point_u`` in {U} at
    ``tilt_rad``, from the configuration ``start_config``."""

    start_point_u: np.ndarray
    end_point_u: np.ndarray
    tilt_rad: float
    start_config: np.ndarray
    line: Any = None
    """the calibrated model's line (:class:`~tiltx_mission.kinematics.insertion.InsertionLine`),
    None for a constant-curvature insertion"""


def model_line_path(line: Any, s_from: float = 0.0, s_to: float = 1.0, start: np.ndarray | None = None) -> SampledPath:
    """A stretch s_from → s_to of a calibrated-model insertion line: the knots' configurations
    (exact solutions on the model), linear between them; ``start`` pins the first configuration
    (the commanded one, when backing out from where the arm stopped on the line)."""
    first = line.at(s_from) if start is None else np.asarray(start, dtype=float).copy()
    last = line.at(s_to)
    n = max(2, math.ceil(abs(s_to - s_from) * (len(line.configs) - 1) - 1e-9))

    def f_batch(u: np.ndarray) -> np.ndarray:
        ua = np.asarray(u, dtype=float)
        q = np.asarray(line.at(s_from + ua * (s_to - s_from)), dtype=float)
        q[ua <= 0.0] = first
        q[ua >= 1.0] = last
        return q

    return SampledPath(lambda u: f_batch(np.array([u]))[0], n=n, f_batch=f_batch)


def cartesian_line(
    model: Any, tolerance_m: float, start: np.ndarray, p0: np.ndarray, p1: np.ndarray, tilt_rad: float
) -> SampledPath:
    """Tip along the straight line p0 → p1 (in {U}) at fixed tilt, each sample an IK solution of
    ``model`` (tilt fixed, extension free: closed form; a miss beyond ``tolerance_m`` is a
    LimitError). φ is kept continuous with the start's φ and left unchanged where the section
    is straight (it is undefined there)."""
    phi_ref = float(start[PHI])
    tol = tolerance_m

    def solve(points: np.ndarray) -> np.ndarray:
        sol = model.ik(points, frame="U", tilt_rad=tilt_rad, raise_unreachable=False)
        err = np.atleast_1d(np.asarray(sol.error_m, dtype=float))
        if np.any(err > tol):
            i = int(np.argmax(err > tol))
            bad = np.atleast_2d(points)[i]
            p = ", ".join(f"{x * 1000:.1f}" for x in bad)
            raise LimitError(
                f"the straight line leaves the reachable workspace at ({p}) mm in {{U}}: the nearest "
                f"configuration at this tilt misses it by {err[i] * 1000:.1f} mm"
            )
        q = np.stack(
            [
                np.full(err.shape, tilt_rad),
                np.atleast_1d(sol.extension_m),
                np.atleast_1d(sol.kappa_per_m),
                np.atleast_1d(sol.phi_rad),
            ],
            axis=-1,
        ).astype(float)
        neg = q[:, KAPPA] < 0  # (−κ, φ) is (κ, φ + π)
        q[neg, KAPPA] *= -1
        q[neg, PHI] += math.pi
        q[:, PHI] = phi_ref + (q[:, PHI] - phi_ref + math.pi) % (2 * math.pi) - math.pi
        q[np.abs(q[:, KAPPA]) < 1e-6, PHI] = phi_ref
        return q

    def f(s: float) -> np.ndarray:
        if s <= 0.0:
            return start.copy()
        return solve((p0 + s * (p1 - p0))[None, :])[0]

    def f_batch(ss: np.ndarray) -> np.ndarray:
        q = solve(p0[None, :] + ss[:, None] * (p1 - p0)[None, :])
        q[ss <= 0.0] = start
        return q

    return SampledPath(f, n=200, f_batch=f_batch)


@dataclass(frozen=True, eq=False)
class PlannedLine:
    """A calibrated-model insertion line planned ahead (with the mission plan): ``line`` (an
    :class:`~tiltx_mission.kinematics.insertion.InsertionLine`, followed or with the reason it
    cannot be) from configuration ``start`` by ``distance_m`` along ``direction_u`` (unit, {U};
    None: the tip tangent)."""

    start: tuple[float, float, float, float]
    distance_m: float
    direction_u: tuple[float, float, float] | None
    line: Any

    SAME = 1e-12
    """how close a start, distance and direction must be to the planned ones (the plan's goals
    reach the controller as the same floats: this only absorbs a last-bit difference)"""

    def matches(self, start: np.ndarray, distance_m: float, direction_u: np.ndarray | None) -> bool:
        """Whether this is the line of an insertion from ``start`` by ``distance_m`` along
        ``direction_u`` (unit or None)."""
        if abs(distance_m - self.distance_m) > self.SAME:
            return False
        if (direction_u is None) != (self.direction_u is None):
            return False
        if (
            direction_u is not None
            and self.direction_u is not None
            and not np.allclose(direction_u, self.direction_u, rtol=0.0, atol=self.SAME)
        ):
            return False
        return bool(np.allclose(np.asarray(start, dtype=float), self.start, rtol=0.0, atol=self.SAME))


class Insertions:
    """The insertions made, the calibrated tip frames remembered, the last insertion's model
    (see the module docstring)."""

    FRAMES_KEPT = 32

    def __init__(self) -> None:
        self._made: list[Insertion] = []
        self._frames: collections.OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = collections.OrderedDict()
        self._last_model: str | None = None
        self._last_reason: str | None = None

    @property
    def made(self) -> tuple[Insertion, ...]:
        """The insertions to back out of, oldest first."""
        return tuple(self._made)

    @property
    def count(self) -> int:
        return len(self._made)

    def add(self, ins: Insertion) -> None:
        self._made.append(ins)

    def adder(self, ins: Insertion) -> Callable[[], None]:
        """A callback that records ``ins`` (for the move that makes it, when it completes)."""
        return lambda: self._made.append(ins)

    def part_adder(self, ins: Insertion) -> Callable[[], None]:
        """A callback that records ``ins`` for the move that makes it when that move ends part-way
        (a fault, a cancel): the tip may be inside, so there is still something to back out of. An
        insertion from the same start already recorded (the emergency retract's brake inside it
        records its own first) is not recorded twice."""

        def add() -> None:
            if not any(np.array_equal(m.start_config, ins.start_config) for m in self._made):
                self._made.append(ins)

        return add

    def forget(self) -> None:
        """Nothing to back out of any more (the arm left the insertions by another path)."""
        self._made.clear()

    def remember(self, q: np.ndarray, tip: np.ndarray, tangent: np.ndarray) -> None:
        """The tip frame (position, tangent in {U}) of configuration ``q`` on the calibrated model."""
        self._frames[np.asarray(q, dtype=float).tobytes()] = (tip.copy(), tangent.copy())
        while len(self._frames) > self.FRAMES_KEPT:
            self._frames.popitem(last=False)

    def frame(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The remembered tip frame of ``q`` (copies), None when there is none."""
        hit = self._frames.get(np.asarray(q, dtype=float).tobytes())
        return None if hit is None else (hit[0].copy(), hit[1].copy())

    def followed(self, model: str, reason: str | None) -> None:
        """The last insertion followed ``model`` (``physical`` or ``constant_curvature``, the
        reason the calibrated model was not used)."""
        self._last_model, self._last_reason = model, reason

    @property
    def last_model(self) -> tuple[str | None, str | None]:
        return self._last_model, self._last_reason
