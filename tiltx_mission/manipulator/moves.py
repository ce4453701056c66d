"""The public moves, and the lockout.

Each move is a coroutine that returns the final commanded configuration when the move ends:
:meth:`~Moves.move_to`, :meth:`~Moves.tilt`, :meth:`~Moves.extend`, :meth:`~Moves.bend` and
:meth:`~Moves.tip_target` (to an IK solution) are straight lines in configuration space;
:meth:`~Moves.stow` backs out of any insertion, straightens, pulls the telescope in and tilts to
``model.stowed``. :meth:`~Moves.emergency_retract` is the failsafe's: it preempts the move under
way (braking on its path, from the goals that really went out), backs out of the insertions and
stows, at the retract speed. :meth:`~Moves.lockout` refuses every move but that one from then on. Pause, resume and cancel are the
streaming layer's (:mod:`~tiltx_mission.manipulator.streaming`, the one writer of the status and
the active move).
Insertions (``insert``, ``retract``) are in :mod:`~tiltx_mission.manipulator.insertion`, how a
move is planned and run in :mod:`~tiltx_mission.manipulator.planning`."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

import numpy as np

from tiltx_mission.errors import LimitError
from tiltx_mission.manipulator.errors import ManipulatorBusy, ManipulatorFault, MoveCancelled
from tiltx_mission.manipulator.insertion import Insertions, _Insertion
from tiltx_mission.manipulator.maps import as_config
from tiltx_mission.manipulator.planning import _Move, _Segment
from tiltx_mission.manipulator.streaming import Streaming
from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT, AxisLimits, shortest_phi
from tiltx_mission.messages import ArmConfig, MoveStatus


class Moves(Insertions, Streaming):
    """The controller's public moves (see the module docstring)."""

    # ------------------------------------------------------------------ moves: API

    async def move_to(self, config: ArmConfig | Sequence[float], speed_factor: float = 1.0) -> ArmConfig:
        """Straight line in configuration space to ``config``."""
        start = self._current()
        self._forget_insertions()
        return await self._run_move("move_to", [self._line(start, as_config(config), self._limits(speed_factor))])

    async def tilt(self, tilt_rad: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self._current()
        goal = start.copy()
        goal[TILT] = tilt_rad
        self._forget_insertions()
        return await self._run_move("tilt", [self._line(start, goal, self._limits(speed_factor))])

    async def extend(self, extension_m: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self._current()
        goal = start.copy()
        goal[EXT] = extension_m
        self._forget_insertions()
        return await self._run_move("extend", [self._line(start, goal, self._limits(speed_factor))])

    async def bend(self, kappa_per_m: float, phi_rad: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self._current()
        goal = start.copy()
        goal[KAPPA] = kappa_per_m
        goal[PHI] = phi_rad
        if abs(start[KAPPA]) < 1e-9:
            start[PHI] = shortest_phi(phi_rad, start[PHI])  # same equivalence class, no motor change
        self._forget_insertions()
        return await self._run_move("bend", [self._line(start, goal, self._limits(speed_factor))])

    def _solve(self, point_u: Sequence[float], tilt_rad: float | None, extension_m: float | None) -> np.ndarray:
        sol = self.model.ik(np.asarray(point_u, dtype=float), frame="U", tilt_rad=tilt_rad, extension_m=extension_m)
        q = np.array([sol.tilt_rad, sol.extension_m, sol.kappa_per_m, sol.phi_rad], dtype=float)
        if not (sol.error_m <= self.ik_tolerance_m):
            p = ", ".join(f"{x * 1000:.1f}" for x in point_u)
            raise LimitError(
                f"tip target ({p}) mm in {{U}} is not reachable: the best configuration misses it by "
                f"{sol.error_m * 1000:.1f} mm (tolerance {self.ik_tolerance_m * 1000:.1f} mm)"
            )
        return q

    async def tip_target(
        self,
        point_u: Sequence[float],
        tilt_rad: float | None = None,
        extension_m: float | None = None,
        speed_factor: float = 1.0,
    ) -> ArmConfig:
        """Move (a straight line in configuration space) to the IK solution for a tip point in {U}."""
        start = self._current()
        goal = self._solve(point_u, tilt_rad, extension_m)
        self._forget_insertions()
        return await self._run_move("tip_target", [self._line(start, goal, self._limits(speed_factor))])

    def _stow_segments(self, start: np.ndarray, limits: AxisLimits) -> list[_Segment]:
        """Straighten and pull the telescope in first, then tilt to the stowed configuration."""
        stowed = as_config(self.model.stowed)
        mid = start.copy()
        mid[KAPPA] = stowed[KAPPA]
        mid[EXT] = stowed[EXT]
        mid[PHI] = stowed[PHI] if abs(start[KAPPA]) < 1e-9 else start[PHI]
        segs = []
        if np.any(np.abs(mid - start) > 1e-12):
            segs.append(self._line(start, mid, limits))
        segs.append(self._line(mid, stowed, limits))
        return segs

    async def stow(self, speed_factor: float = 1.0) -> ArmConfig:
        """To ``model.stowed``: straighten and retract the telescope, then tilt."""
        start = self._current()
        limits = self._limits(speed_factor)
        segs, q = self._retract_segments(start, limits)
        segs += self._stow_segments(q, limits)
        return await self._run_move("stow", segs, on_complete=self._forget_insertions)

    async def emergency_retract(self) -> ArmConfig:
        """The failsafe: cancel the current move (braking on its path), back out of any insertion,
        and stow — all at ``limits.retract_speed_factor`` × the normal limits, with the tendons
        compensated every tick as always. Refused (ManipulatorFault) while a servo is missing or
        in hardware error; allowed after a tracking-error or limit fault, which it clears."""
        if not self._active:
            raise ManipulatorBusy("emergency retract: the controller is not active")
        current = self._move
        if current is not None and current.name == "emergency_retract":
            return await asyncio.shield(current.future)  # already retracting: join it
        if current is not None and self._batch is not None and not self._batch.done():
            # plan from the ticks that went out: stop the batch under way and wait for its end
            self._stop_batch.set()
            boundary: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._boundary_waiters.append(boundary)
            await boundary
            current = self._move
            if current is not None and current.name == "emergency_retract":
                return await asyncio.shield(current.future)
        if self.status == MoveStatus.fault:
            problem = self._servo_problem()
            if problem is None and self.faults.bus_errors:
                problem = "the last bus transaction failed"
            if problem is not None:
                raise ManipulatorFault(f"emergency retract refused: {problem} (fault: {self.faults.reason})")
            if self.faults.kind == "tracking":
                self._adopt_measured()  # the arm is where it was read, not where it was told to be
            self._leave_fault()
        factor = self.profile.limits.retract_speed_factor
        limits = self._limits(factor, allow_faster=True)
        t = self.move_time()
        segs: list[_Segment] = []
        start = self._current()
        old = self._move
        if old is not None and old.current.traj is not None:
            traj = old.current.traj
            # brake harder only where the servos can follow (no finite Profile Acceleration)
            traj.pause(t, decel_factor=factor if bool(np.all(np.isinf(self.maps.motor_amax_rad_s2))) else 1.0)
            brake_seg = _Segment(traj.path, traj.limits, finish_on_stop=True, traj=traj)
            segs.append(brake_seg)
            start = traj.sample(traj.t_end).q
            if old.name == "insert":
                # braking inside an insertion: it counts as one to back out of
                p0, _ = self.tip_frame(traj.path.start)
                self._insertions.append(_Insertion(p0, p0, float(traj.path.start[TILT]), traj.path.start.copy()))
        back, q = self._retract_segments(start, limits)
        segs += back
        segs += self._stow_segments(q, limits)
        # validate the new part only (the braking segment stays on the already validated path)
        self._validate("emergency_retract", segs[1:] if old is not None and segs and segs[0].finish_on_stop else segs)
        if segs and segs[0].finish_on_stop:
            segs[0].duration_est = max(0.0, segs[0].traj.t_end - t) if segs[0].traj is not None else 0.0
        fut: asyncio.Future[ArmConfig] = asyncio.get_running_loop().create_future()
        move = _Move(name="emergency_retract", segments=segs, future=fut, on_complete=self._forget_insertions)
        if old is not None:
            self._end_move(old, MoveCancelled("preempted by emergency_retract"))
        self._start_move(move)
        return await fut

    # ------------------------------------------------------------------ lockout
    def lockout(self, reason: str) -> None:
        """From now on refuse every move (:class:`MoveLockedOut`) but :meth:`emergency_retract`;
        a failsafe sets it, synchronously, the moment it is decided. Never lifted in a run. A
        move under way is left to the failsafe (its retract preempts it)."""
        if self._lockout is None:
            self._lockout = reason

    @property
    def locked_out(self) -> str | None:
        return self._lockout
