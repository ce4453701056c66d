"""The public moves, insertions, the emergency retract and the lockout.

Each move is a coroutine that returns the final commanded configuration when the move ends:
:meth:`~Moves.move_to`, :meth:`~Moves.tilt`, :meth:`~Moves.extend`, :meth:`~Moves.bend` and
:meth:`~Moves.tip_target` (to an IK solution) are straight lines in configuration space;
:meth:`~Moves.insert` moves the tip along a straight line, :meth:`~Moves.retract` backs out of
the insertions made; :meth:`~Moves.stow` backs out of any insertion, straightens, pulls the
telescope in and tilts to ``model.stowed``. :meth:`~Moves.emergency_retract` is the failsafe's:
it preempts the move under way (braking on its path, from the goals that really went out), backs
out of the insertions and stows, at the retract speed. :meth:`~Moves.lockout` refuses every move
but that one from then on.

Every move is planned by the planner (:mod:`~tiltx_mission.manipulator.planning`, pure), then
handed to the stream (:mod:`~tiltx_mission.manipulator.streaming`, the one owner of the status
and the active move); the insertions made are the :class:`~tiltx_mission.manipulator.insertion.Insertions`
part's."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence

import numpy as np

from tiltx_mission.errors import UserError
from tiltx_mission.manipulator.errors import ManipulatorBusy, ManipulatorFault, MoveLockedOut
from tiltx_mission.manipulator.insertion import Insertion
from tiltx_mission.manipulator.maps import as_config, log
from tiltx_mission.manipulator.planning import MovePlan, Segment
from tiltx_mission.manipulator.streaming import Streaming
from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT, shortest_phi
from tiltx_mission.messages import ArmConfig, MoveStatus


class Moves(Streaming):
    """The controller's public moves (see the module docstring)."""

    # ------------------------------------------------------------------ moves

    async def move_to(self, config: ArmConfig | Sequence[float], speed_factor: float = 1.0) -> ArmConfig:
        """Straight line in configuration space to ``config``."""
        start = self.current()
        self._insertions.forget()
        seg = self.planner.line(start, as_config(config), self.planner.limits(speed_factor))
        return await self._run_move("move_to", [seg])

    async def tilt(self, tilt_rad: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self.current()
        goal = start.copy()
        goal[TILT] = tilt_rad
        self._insertions.forget()
        return await self._run_move("tilt", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def extend(self, extension_m: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self.current()
        goal = start.copy()
        goal[EXT] = extension_m
        self._insertions.forget()
        return await self._run_move("extend", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def bend(self, kappa_per_m: float, phi_rad: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self.current()
        goal = start.copy()
        goal[KAPPA] = kappa_per_m
        goal[PHI] = phi_rad
        if abs(start[KAPPA]) < 1e-9:
            start[PHI] = shortest_phi(phi_rad, start[PHI])  # same equivalence class, no motor change
        self._insertions.forget()
        return await self._run_move("bend", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def tip_target(
        self,
        point_u: Sequence[float],
        tilt_rad: float | None = None,
        extension_m: float | None = None,
        speed_factor: float = 1.0,
    ) -> ArmConfig:
        """Move (a straight line in configuration space) to the IK solution for a tip point in {U}."""
        start = self.current()
        goal = self.planner.solve_tip(point_u, tilt_rad, extension_m)
        self._insertions.forget()
        return await self._run_move("tip_target", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def stow(self, speed_factor: float = 1.0) -> ArmConfig:
        """To ``model.stowed``: straighten and retract the telescope, then tilt."""
        start = self.current()
        limits = self.planner.limits(speed_factor)
        segs, q = self.planner.back_out(start, limits, self._insertions.made, self._running_insert())
        segs += self.planner.stow(q, limits)
        return await self._run_move("stow", segs, on_complete=self._insertions.forget)

    # ------------------------------------------------------------------ insertions

    @property
    def insertions(self) -> int:
        """How many insertions :meth:`retract` would back out of (0: none)."""
        return self._insertions.count

    @property
    def last_insertion_model(self) -> tuple[str | None, str | None]:
        """(model, reason) of the last insertion planned: ``physical`` (the calibrated model's line)
        or ``constant_curvature`` with the reason the calibrated model was not used (None when the
        profile is not calibrated)."""
        return self._insertions.last_model

    def tip_frame(self, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(tip position, tip tangent) in {U} of a configuration (the commanded one by default): the
        calibrated model's when the profile is calibrated (from the frames an insertion remembered,
        else one statics solve), constant curvature's otherwise."""
        q = self.current() if q is None else np.asarray(q, dtype=float)
        solver = self.planner.calibrated_solver
        if solver is None:
            return self.planner.cc_tip_frame(q)
        hit = self._insertions.frame(q)
        if hit is not None:
            return hit
        from tiltx_mission.kinematics.insertion import tip_frame_u

        tip, tangent = tip_frame_u(solver, q)
        self._insertions.remember(q, tip, tangent)
        return tip, tangent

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
        start = self.current()
        limits = self.planner.limits(speed_factor)
        d = None
        if direction_u is not None:
            d = np.asarray(direction_u, dtype=float)
            nd = float(np.linalg.norm(d))
            if not nd > 0:
                raise UserError("insert: direction_u must be a non-zero vector")
            d = d / nd
        if self.planner.calibrated_solver is not None:
            if self.move_name is not None:
                raise ManipulatorBusy(f"cannot start 'insert': move '{self.move_name}' is running")
            line = await asyncio.to_thread(self.planner.calibrated_line, start, distance_m, d)
            if self._lockout is not None:
                raise MoveLockedOut(f"cannot start 'insert': {self._lockout}")
            cmd = self.commanded_q
            if self.move_name is not None or cmd is None or not np.array_equal(cmd, start):
                raise ManipulatorBusy("cannot start 'insert': the arm moved while its line was planned")
            # the failsafe's lookup of this frame must not solve statics
            self._insertions.remember(start, *self.planner.line_start_frame(start, line))
            if line.ok:
                seg, ins = self.planner.along_line(start, line, limits)
                self._insertions.remember(seg.path.start, line.start_point_u, line.start_tangent_u)
                self._insertions.followed("physical", None)
                return await self._run_move("insert", [seg], on_complete=self._insertions.adder(ins))
            self._insertions.followed("constant_curvature", line.reason)
            log.warning("insert: the constant-curvature line is used (the fallback): %s", line.reason)
        seg, ins = self.planner.cc_insertion(start, distance_m, d, limits)
        return await self._run_move("insert", [seg], on_complete=self._insertions.adder(ins))

    async def retract(self, speed_factor: float = 1.0) -> ArmConfig:
        """Undo the insertion(s): back along the line(s), then bending to 0 (tilt, extension kept)."""
        start = self.current()
        limits = self.planner.limits(speed_factor)
        segs, q = self.planner.back_out(start, limits, self._insertions.made, self._running_insert())
        straight = q.copy()
        straight[KAPPA] = 0.0
        segs.append(self.planner.line(q, straight, limits))
        return await self._run_move("retract", segs, on_complete=self._insertions.forget)

    def _running_insert(self) -> Segment | None:
        """The segment of an insert under way (None when the active move is no insert)."""
        return self.running_segment if self.move_name == "insert" else None

    # ------------------------------------------------------------------ running a move

    async def _run_move(
        self, name: str, segments: list[Segment], *, on_complete: Callable[[], None] | None = None
    ) -> ArmConfig:
        """Check the move may start, check its plan (nothing is written when either fails), stream it."""
        if self._lockout is not None:
            raise MoveLockedOut(f"cannot start '{name}': {self._lockout}")
        self.check_start(name)
        plan = self.planner.plan(name, segments)
        return await self.start(plan, on_complete)

    async def emergency_retract(self) -> ArmConfig:
        """The failsafe: cancel the current move (braking on its path), back out of any insertion,
        and stow — all at ``limits.retract_speed_factor`` × the normal limits, with the tendons
        compensated every tick as always. Refused (ManipulatorFault) while a servo is missing or
        in hardware error; allowed after a tracking-error or limit fault, which it clears."""
        if not self.active:
            raise ManipulatorBusy("emergency retract: the controller is not active")
        joined = self._retract_under_way()
        if joined is not None:
            return await joined  # already retracting: join it
        if self.move_name is not None and self.batch_running:
            # plan from the ticks that went out: stop the batch under way and wait for its end
            await self.end_batch()
            joined = self._retract_under_way()
            if joined is not None:
                return await joined
        if self.status == MoveStatus.fault:
            problem = self.servo_problem()
            if problem is None and self.faults.bus_errors:
                problem = "the last bus transaction failed"
            if problem is not None:
                raise ManipulatorFault(f"emergency retract refused: {problem} (fault: {self.faults.reason})")
            if self.faults.kind == "tracking":
                self.adopt_measured()  # the arm is where it was read, not where it was told to be
            self.clear_fault()
        factor = self.profile.limits.retract_speed_factor
        limits = self.planner.limits(factor, allow_faster=True)
        t = self.move_time()
        start = self.current()
        running = self._running_insert()
        # brake harder only where the servos can follow (no finite Profile Acceleration)
        braking = self.brake(t, factor if bool(np.all(np.isinf(self.maps.motor_amax_rad_s2))) else 1.0)
        first: list[Segment] = []
        if braking is not None:
            first.append(
                Segment(
                    braking.path,
                    braking.limits,
                    finish_on_stop=True,
                    bounds=braking.extra,
                    duration_est=max(0.0, braking.t_end - t),
                )
            )
            start = braking.sample(braking.t_end).q
            if running is not None:
                # braking inside an insertion: it counts as one to back out of
                p0, _ = self.tip_frame(braking.path.start)
                q0 = braking.path.start
                self._insertions.add(Insertion(p0, p0, float(q0[TILT]), q0.copy()))
        back, q = self.planner.back_out(start, limits, self._insertions.made, running)
        # check the new part only (the braking segment stays on the already checked path)
        plan = self.planner.plan("emergency_retract", back + self.planner.stow(q, limits))
        if first:
            plan = MovePlan(plan.name, (*first, *plan.segments))
        return await self.preempt(plan, self._insertions.forget, braking, "preempted by emergency_retract")

    def _retract_under_way(self) -> asyncio.Future[ArmConfig] | None:
        fut = self.move_future
        return asyncio.shield(fut) if fut is not None and self.move_name == "emergency_retract" else None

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
