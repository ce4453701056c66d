"""A move from request to end: its segments, planning and checking it, starting, sampling and
ending it.

A move is a list of segments (``_Segment``: a path in configuration space and the axis limits),
each run as a time-optimal :class:`~tiltx_mission.manipulator.trajectory.Trajectory` under the
axis limits × ``speed_factor`` and the motor caps (``_motor_bounds``: ``motor_speed_margin`` ×
each servo's profile velocity and acceleration). Before it starts every configuration it would
stream is checked against the limits (``_validate``: a
:class:`~tiltx_mission.errors.LimitError` naming the limit, nothing written), and
``_run_move`` hands it to the stream (one move at a time; none in a fault or after a lockout).
The tick samples it at the trajectory time (``_sample_move``: the hand-over to the next segment,
pause, cancel) and ``_end_move`` ends it (its awaitable's result or exception). The public moves
are in :mod:`~tiltx_mission.manipulator.moves` and :mod:`~tiltx_mission.manipulator.insertion`."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.manipulator.core import ControllerCore
from tiltx_mission.manipulator.errors import ManipulatorBusy, ManipulatorFault, MoveLockedOut
from tiltx_mission.manipulator.trajectory import (
    KAPPA,
    PHI,
    AxisLimits,
    ExtraBounds,
    LinePath,
    Path,
    SampledPath,
    Trajectory,
    shortest_phi,
)
from tiltx_mission.messages import ArmConfig, MoveStatus


@dataclass
class _Segment:
    path: Path
    limits: AxisLimits
    finish_on_stop: bool = False  # a braking segment ends when it comes to rest
    traj: Trajectory | None = None
    duration_est: float = 0.0


@dataclass
class _Move:
    name: str
    segments: list[_Segment]
    future: asyncio.Future[ArmConfig]
    index: int = 0
    paused: bool = False
    cancelling: bool = False
    cancel_reason: str = "cancelled"
    on_complete: Callable[[], None] | None = None

    @property
    def current(self) -> _Segment:
        return self.segments[self.index]


class MovePlanning(ControllerCore):
    """The controller's move planning, start, sampling and end (see the module docstring)."""

    if TYPE_CHECKING:  # the streaming layer's (streaming.py)

        @property
        def status(self) -> MoveStatus: ...

        def _start_move(self, move: _Move) -> None: ...

    # ------------------------------------------------------------------ moves: sampling

    def _start_segment(self, seg: _Segment, t: float) -> Trajectory:
        if seg.traj is None:
            seg.traj = self._make_traj(seg.path, seg.limits, t)
        return seg.traj

    def _sample_move(self, move: _Move, t: float) -> tuple[np.ndarray, bool, bool, bool, float]:
        """Commanded configuration at t: (q, move finished, stopped because of a cancel, at rest
        because paused, progress 0..1). A segment that ends at t hands over to the next one."""
        while True:
            seg = move.current
            traj = self._start_segment(seg, t)
            if move.paused and not traj.paused:
                traj.pause(t)
            smp = traj.sample(t)
            seg_done = smp.done or (seg.finish_on_stop and smp.stopped)
            total = sum(s.duration_est for s in move.segments) or 1.0
            before = sum(s.duration_est for s in move.segments[: move.index])
            progress = min(1.0, (before + smp.s * seg.duration_est) / total)
            if move.cancelling and smp.stopped:
                return smp.q, False, True, False, progress
            if not seg_done or move.paused:
                return smp.q, False, False, bool(move.paused and smp.stopped), progress
            if move.index + 1 >= len(move.segments):
                return smp.q, True, False, False, 1.0
            # next segment starts from here, now
            move.index += 1
            nxt = move.segments[move.index]
            nxt.traj = self._make_traj(nxt.path, nxt.limits, t)
            if move.paused:
                nxt.traj.pause(t)

    # ------------------------------------------------------------------ moves: planning

    def _limits(self, speed_factor: float, allow_faster: bool = False) -> AxisLimits:
        if not speed_factor > 0:
            raise UserError(f"speed_factor must be positive (got {speed_factor})")
        if speed_factor > 1.0 and not allow_faster:
            raise UserError(f"speed_factor must be at most 1 (got {speed_factor})")
        return AxisLimits.from_profile(self.profile, speed_factor)

    def _motor_bounds(self, path: Path, n: int = 100) -> ExtraBounds:
        """Motor-angle derivative bounds along a path (from samples, 5 % margin) and the motor
        caps: ``motor_speed_margin`` × each servo's profile velocity and profile acceleration."""
        if isinstance(path, SampledPath):
            qs = path.grid_q
            n = len(qs) - 1
        else:
            ss = np.linspace(0.0, 1.0, n + 1)
            qs = np.array([path.at(float(s)) for s in ss])
        m = np.asarray(self.model.config_to_motors(qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]), dtype=float)
        d1 = np.abs(np.diff(m, axis=0)).max(axis=0) * n * 1.05
        d2 = (np.abs(np.diff(m, 2, axis=0)).max(axis=0) * n * n * 1.05) if n >= 2 else np.zeros(5)
        return ExtraBounds(d1=d1, d2=d2, v=self.motor_speed_cap_rad_s, a=self.motor_accel_cap_rad_s2)

    def _make_traj(self, path: Path, limits: AxisLimits, t0: float) -> Trajectory:
        return Trajectory(path, limits, t0, extra=self._motor_bounds(path))

    def _validate(self, name: str, segments: list[_Segment]) -> None:
        """Check every configuration the move would stream (tick resolution) before starting."""
        for k, seg in enumerate(segments):
            traj = self._make_traj(seg.path, seg.limits, 0.0)
            seg.duration_est = traj.duration
            n = max(20, math.ceil(traj.duration / self.period_s))
            ss = np.linspace(0.0, 1.0, n + 1)
            if isinstance(seg.path, SampledPath):
                qs = seg.path.grid_q  # exact path points (IK solutions); each tick is checked again
            elif isinstance(seg.path, LinePath):
                qs = seg.path.start[None, :] + ss[:, None] * seg.path.delta[None, :]
                qs[-1] = seg.path.goal
            else:
                qs = np.array([seg.path.at(float(s)) for s in ss])
            v = self.maps.first_violation(qs)
            if v is not None:
                where = f" (segment {k + 1} of {len(segments)})" if len(segments) > 1 else ""
                raise LimitError(f"move '{name}' rejected{where}: {v}")

    async def _run_move(
        self,
        name: str,
        segments: list[_Segment],
        *,
        on_complete: Callable[[], None] | None = None,
    ) -> ArmConfig:
        if self._lockout is not None:
            raise MoveLockedOut(f"cannot start '{name}': {self._lockout}")
        if not self._active:
            raise ManipulatorBusy(f"cannot start '{name}': the controller is not active")
        if self.status == MoveStatus.fault:
            raise ManipulatorFault(f"cannot start '{name}': {self.faults.reason}")
        if self._move is not None:
            raise ManipulatorBusy(f"cannot start '{name}': move '{self._move.name}' is running")
        self._validate(name, segments)
        fut: asyncio.Future[ArmConfig] = asyncio.get_running_loop().create_future()
        move = _Move(name=name, segments=segments, future=fut, on_complete=on_complete)
        self._start_move(move)
        return await fut

    def _line(self, start: np.ndarray, goal: np.ndarray, limits: AxisLimits) -> _Segment:
        goal = goal.copy()
        goal[PHI] = shortest_phi(start[PHI], goal[PHI])
        if abs(goal[KAPPA]) < 1e-9 and abs(start[KAPPA]) < 1e-9:
            goal[PHI] = start[PHI]  # φ is undefined when straight: do not spin it
        return _Segment(LinePath(start, goal), limits)
