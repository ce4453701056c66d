"""Straight-line insertions of the tip, and backing out of them.

:meth:`~Insertions.insert` moves the tip along a straight line at constant tilt (the tip
tangent by default). On a calibrated profile the line is the calibrated model's (its tip and
tangent at the start, its IK at every knot, planned in a thread:
:mod:`tiltx_mission.kinematics.insertion`); when that model cannot follow it, and on constant
curvature, each tick is a closed-form IK solution (``_cartesian_line``). The insertions made are
recorded; :meth:`~Insertions.retract` backs out of them along the same lines (last first) and
straightens, and ``_retract_segments`` is what ``stow`` and the failsafe's
``emergency_retract`` (:mod:`~tiltx_mission.manipulator.moves`) back out along too. Also here:
the tip frame of a configuration (:meth:`~Insertions.tip_frame`)."""

from __future__ import annotations

import asyncio
import collections
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.manipulator.errors import ManipulatorBusy, MoveLockedOut
from tiltx_mission.manipulator.maps import log
from tiltx_mission.manipulator.planning import MovePlanning, _Segment
from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT, AxisLimits, SampledPath
from tiltx_mission.messages import ArmConfig
from tiltx_mission.profile import HardwareProfile


@dataclass
class _Insertion:
    start_point_u: np.ndarray
    end_point_u: np.ndarray
    tilt_rad: float
    start_config: np.ndarray
    line: Any = None
    """the calibrated model's line (:class:`~tiltx_mission.kinematics.insertion.InsertionLine`),
    None for a constant-curvature insertion"""


class _ModelLinePath(SampledPath):
    """A stretch s_from → s_to of a calibrated-model insertion line: the knots' configurations
    (exact solutions on the model), linear between them; ``start`` pins the first configuration
    (the commanded one, when backing out from where the arm stopped on the line)."""

    def __init__(self, line: Any, s_from: float = 0.0, s_to: float = 1.0, start: np.ndarray | None = None) -> None:
        self.line = line
        first = line.at(s_from) if start is None else np.asarray(start, dtype=float).copy()
        last = line.at(s_to)
        n = max(2, math.ceil(abs(s_to - s_from) * (len(line.configs) - 1) - 1e-9))

        def f_batch(u: np.ndarray) -> np.ndarray:
            ua = np.asarray(u, dtype=float)
            q = np.asarray(line.at(s_from + ua * (s_to - s_from)), dtype=float)
            q[ua <= 0.0] = first
            q[ua >= 1.0] = last
            return q

        super().__init__(lambda u: f_batch(np.array([u]))[0], n=n, f_batch=f_batch)


class _CalibratedInsertions:
    """What the controller keeps for insertions on a calibrated profile: the solver (the one tip
    targets use), the tip frames of the configurations insertions started from (the failsafe's
    retract looks them up, it must not solve statics), and the last insertion's model and reason."""

    def __init__(self, profile: HardwareProfile) -> None:
        self.profile = profile
        self._solver: Any = None
        self.frames: collections.OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = collections.OrderedDict()
        self.last_model: str | None = None
        self.last_reason: str | None = None

    @property
    def solver(self) -> Any:
        """A :class:`~tiltx_mission.kinematics.tip.TipSolver` when the profile is calibrated, else None."""
        if not self.profile.calibrated:
            return None
        if self._solver is None:
            from tiltx_mission.kinematics.tip import TipSolver

            self._solver = TipSolver(self.profile)
        return self._solver

    def remember(self, q: np.ndarray, tip: np.ndarray, tangent: np.ndarray) -> None:
        self.frames[np.asarray(q, dtype=float).tobytes()] = (tip.copy(), tangent.copy())
        while len(self.frames) > 32:
            self.frames.popitem(last=False)


class Insertions(MovePlanning):
    """The controller's insertions, retract and tip frames (see the module docstring)."""

    @property
    def insertions(self) -> int:
        """How many insertions :meth:`retract` would back out of (0: none)."""
        return len(self._insertions)

    def tip_frame(self, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(tip position, tip tangent) in {U} of a configuration (the commanded one by default): the
        calibrated model's when the profile is calibrated (from the frames an insertion remembered,
        else one statics solve), constant curvature's otherwise."""
        q = self._current() if q is None else np.asarray(q, dtype=float)
        solver = self._calibrated.solver
        if solver is None:
            return self._cc_tip_frame(q)
        hit = self._calibrated.frames.get(q.tobytes())
        if hit is not None:
            return hit[0].copy(), hit[1].copy()
        from tiltx_mission.kinematics.insertion import tip_frame_u

        tip, tangent = tip_frame_u(solver, q)
        self._calibrated.remember(q, tip, tangent)
        return tip, tangent

    def _cc_tip_frame(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tip position, tip tangent) in {U} of a configuration on constant curvature."""
        T = np.asarray(self.model.fk(q[TILT], q[EXT], q[KAPPA], q[PHI]), dtype=float)
        return T[:3, 3].copy(), T[:3, 2].copy()

    @property
    def last_insertion_model(self) -> tuple[str | None, str | None]:
        """(model, reason) of the last insertion planned: ``physical`` (the calibrated model's line)
        or ``constant_curvature`` with the reason the calibrated model was not used (None when the
        profile is not calibrated)."""
        return self._calibrated.last_model, self._calibrated.last_reason

    def _cartesian_line(self, start: np.ndarray, p0: np.ndarray, p1: np.ndarray, tilt_rad: float) -> SampledPath:
        """Tip along the straight line p0 → p1 (in {U}) at fixed tilt, each sample an IK solution
        (tilt fixed, extension free: closed form). φ is kept continuous with the start's φ and
        left unchanged where the section is straight (it is undefined there)."""
        phi_ref = float(start[PHI])
        tol = self.ik_tolerance_m

        def solve(points: np.ndarray) -> np.ndarray:
            sol = self.model.ik(points, frame="U", tilt_rad=tilt_rad, raise_unreachable=False)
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

    async def insert(
        self, distance_m: float, direction_u: Sequence[float] | None = None, speed_factor: float = 1.0
    ) -> ArmConfig:
        """Move the tip ``distance_m`` along a straight line (the current tip tangent by default,
        or ``direction_u`` in {U}) at constant tilt; ``retract()`` undoes it along the same line.

        On a calibrated profile the line is the calibrated model's (its tip and tangent at the
        start, its IK at every knot: :mod:`tiltx_mission.kinematics.insertion`, planned in a
        thread); when that model cannot follow it (reach, a limit, statics) the constant-curvature
        line is used and the reason logged (:attr:`last_insertion_model`). On constant curvature
        each tick is an IK solution (closed form)."""
        start = self._current()
        limits = self._limits(speed_factor)
        d = None
        if direction_u is not None:
            d = np.asarray(direction_u, dtype=float)
            nd = float(np.linalg.norm(d))
            if not nd > 0:
                raise UserError("insert: direction_u must be a non-zero vector")
            d = d / nd
        solver = self._calibrated.solver
        if solver is not None:
            if self._move is not None:
                raise ManipulatorBusy(f"cannot start 'insert': move '{self._move.name}' is running")
            from tiltx_mission.kinematics.insertion import plan_insertion

            line = await asyncio.to_thread(plan_insertion, solver, start, distance_m, d)
            if self._lockout is not None:
                raise MoveLockedOut(f"cannot start 'insert': {self._lockout}")
            if self._move is not None or self._cmd is None or not np.array_equal(self._cmd, start):
                raise ManipulatorBusy("cannot start 'insert': the arm moved while its line was planned")
            if np.all(np.isfinite(line.start_point_u)) and np.all(np.isfinite(line.start_tangent_u)):
                self._calibrated.remember(start, line.start_point_u, line.start_tangent_u)
            else:  # the model failed there: the failsafe's lookup must still not solve statics
                self._calibrated.remember(start, *self._cc_tip_frame(start))
            if line.ok:
                path = _ModelLinePath(line)
                self._calibrated.remember(path.start, line.start_point_u, line.start_tangent_u)
                self._calibrated.last_model, self._calibrated.last_reason = "physical", None
                ins = _Insertion(line.start_point_u, line.end_point_u, float(start[TILT]), path.start.copy(), line)
                return await self._run_move(
                    "insert", [_Segment(path, limits)], on_complete=lambda: self._insertions.append(ins)
                )
            self._calibrated.last_model, self._calibrated.last_reason = "constant_curvature", line.reason
            log.warning("insert: the constant-curvature line is used (the fallback): %s", line.reason)
        p0, tangent = self._cc_tip_frame(start)
        d = tangent if d is None else d
        p1 = p0 + distance_m * d
        path_cc = self._cartesian_line(start, p0, p1, float(start[TILT]))
        seg = _Segment(path_cc, limits)
        ins = _Insertion(start_point_u=p0, end_point_u=p1, tilt_rad=float(start[TILT]), start_config=start)
        return await self._run_move("insert", [seg], on_complete=lambda: self._insertions.append(ins))

    def _forget_insertions(self) -> None:
        self._insertions.clear()

    def _insertion_line(self, ins: _Insertion) -> Any:
        """The calibrated-model line of a recorded insertion: its own, or (an insertion the failsafe
        braked inside, recorded by ``emergency_retract`` from the path's start) the running move's."""
        if ins.line is not None:
            return ins.line
        move = self._move
        if move is not None and move.name == "insert":
            path = move.current.path
            if isinstance(path, _ModelLinePath) and np.array_equal(path.start, ins.start_config):
                return path.line
        return None

    def _retract_segments(self, start: np.ndarray, limits: AxisLimits) -> tuple[list[_Segment], np.ndarray]:
        """Back along every recorded insertion line (last first); returns (segments, end config).
        A calibrated-model line is run backwards from where the arm is on it (no IK: its knots);
        a constant-curvature one is solved again from the tip now to the start's tip."""
        segs: list[_Segment] = []
        q = start
        for ins in reversed(self._insertions):
            line = self._insertion_line(ins)
            path: SampledPath | None = None
            if line is not None:
                s_q, off = line.progress_of(q)
                if off <= 1e-6:
                    path = _ModelLinePath(line, s_q, 0.0, start=q)
                else:
                    log.warning("retract: the arm is %.3g off the insertion's line: constant curvature back", off)
            if path is None:
                p_now, _ = self._cc_tip_frame(q)
                p_start, _ = self._cc_tip_frame(np.asarray(ins.start_config, dtype=float))
                path = self._cartesian_line(q, p_now, p_start, ins.tilt_rad)
            # the line ends on the recorded start configuration (or one moving no motor from it)
            segs.append(_Segment(path, limits))
            q = path.goal
        return segs, q

    async def retract(self, speed_factor: float = 1.0) -> ArmConfig:
        """Undo the insertion(s): back along the line(s), then bending to 0 (tilt, extension kept)."""
        start = self._current()
        limits = self._limits(speed_factor)
        segs, q = self._retract_segments(start, limits)
        straight = q.copy()
        straight[KAPPA] = 0.0
        segs.append(self._line(q, straight, limits))
        return await self._run_move("retract", segs, on_complete=self._forget_insertions)
