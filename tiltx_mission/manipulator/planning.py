"""Move planning: what a move will stream, as a pure function of where it starts (:class:`MovePlanner`).

A move is a :class:`MovePlan`: its name and a tuple of :class:`Segment` (a path in configuration
space and the axis limits), each to be run as a time-optimal
:class:`~tiltx_mission.manipulator.trajectory.Trajectory` under the axis limits ×
``speed_factor`` and the motor caps (``motor_speed_margin`` × each servo's profile velocity and
acceleration, and the lag cap: the controller's ``motor_speed_cap_rad_s``). The planner builds
the segments of every move — lines in configuration space (:meth:`MovePlanner.line`), the stow
(:meth:`~MovePlanner.stow`), the tip's straight lines of an insertion on constant curvature
(:meth:`~MovePlanner.cc_insertion`: each sample an IK solution) or along the calibrated model's
line (:meth:`~MovePlanner.calibrated_line`, then :meth:`~MovePlanner.along_line`), backing out of
the insertions made (:meth:`~MovePlanner.back_out`) — and :meth:`~MovePlanner.plan` checks every
configuration the move would stream against the limits (tick resolution; a
:class:`~tiltx_mission.errors.LimitError` naming the limit) and times it, before anything is
written.

Pure: the planner reads its inputs (configurations, limits, the insertions made, the profile and
the model) and returns values; it holds no state of the controller and does no I/O (it only
memoises the calibrated model's solver). What is done with a plan — streaming it, recording an
insertion — is the controller's and the streamer's (:mod:`~tiltx_mission.manipulator.streaming`).

Where a calibrated line comes from is :class:`LineSource`'s: the mission plan's line when the arm
starts the step where the plan said (planned at ``validate`` time, kept with the plan:
:class:`~tiltx_mission.manipulator.insertion.PlannedLine`), else the planner's
:meth:`~MovePlanner.calibrated_line`'s statics in a worker *process* (seconds of statics on a Pi:
in a thread they would hold the GIL against the event loop and the state records would stop), at
a low priority so it only takes the CPU the supervisor leaves: the run's
:class:`~tiltx_mission.kinematics.solver_process.SolverProcess`, whose worker the closed-loop tip
correction shares."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.kinematics.solver_process import SolverProcess
from tiltx_mission.manipulator.insertion import Insertion, PlannedLine, cartesian_line, model_line_path
from tiltx_mission.manipulator.maps import ArmMaps, as_config, log
from tiltx_mission.manipulator.trajectory import (
    EXT,
    KAPPA,
    PHI,
    TILT,
    AxisLimits,
    ExtraBounds,
    LinePath,
    Path,
    SampledPath,
    Trajectory,
    shortest_phi,
)
from tiltx_mission.profile import HardwareProfile


@dataclass(frozen=True)
class Segment:
    """A path and the axis limits to run it under. ``finish_on_stop``: a braking segment ends
    when it comes to rest. ``bounds`` (the motor-angle bounds along the path) and
    ``duration_est`` are set by :meth:`MovePlanner.plan`; ``line`` is the calibrated model's
    insertion line the path runs along (None for any other path)."""

    path: Path
    limits: AxisLimits
    finish_on_stop: bool = False
    bounds: ExtraBounds | None = None
    duration_est: float = 0.0
    line: Any = None

    def trajectory(self, t0: float) -> Trajectory:
        """This segment timed from ``t0``."""
        return Trajectory(self.path, self.limits, t0, extra=self.bounds)


@dataclass(frozen=True)
class MovePlan:
    """A checked move: every segment within the limits at tick resolution, timed and bounded."""

    name: str
    segments: tuple[Segment, ...]


class MovePlanner:
    """Plans and checks moves (see the module docstring).

    ``period_s``: the tick period (clock seconds), the resolution of the check;
    ``motor_speed_cap_rad_s``, ``motor_accel_cap_rad_s2``: the motor caps every move keeps to;
    ``ik_tolerance_m``: how far an IK solution may miss its tip target."""

    def __init__(
        self,
        maps: ArmMaps,
        profile: HardwareProfile,
        *,
        period_s: float,
        motor_speed_cap_rad_s: np.ndarray,
        motor_accel_cap_rad_s2: np.ndarray,
        ik_tolerance_m: float,
    ) -> None:
        self.maps = maps
        self.model = maps.model
        self.profile = profile
        self.period_s = float(period_s)
        self.motor_speed_cap_rad_s = motor_speed_cap_rad_s
        self.motor_accel_cap_rad_s2 = motor_accel_cap_rad_s2
        self.ik_tolerance_m = float(ik_tolerance_m)
        self._solver: Any = None

    # ------------------------------------------------------------------ limits and lines

    def limits(self, speed_factor: float, allow_faster: bool = False) -> AxisLimits:
        """The profile's axis limits × ``speed_factor`` (at most 1 unless ``allow_faster``)."""
        if not speed_factor > 0:
            raise UserError(f"speed_factor must be positive (got {speed_factor})")
        if speed_factor > 1.0 and not allow_faster:
            raise UserError(f"speed_factor must be at most 1 (got {speed_factor})")
        return AxisLimits.from_profile(self.profile, speed_factor)

    def line(self, start: np.ndarray, goal: np.ndarray, limits: AxisLimits) -> Segment:
        """A straight line in configuration space (φ the short way round, and kept where the
        section is straight at both ends: it is undefined there)."""
        goal = goal.copy()
        goal[PHI] = shortest_phi(start[PHI], goal[PHI])
        if abs(goal[KAPPA]) < 1e-9 and abs(start[KAPPA]) < 1e-9:
            goal[PHI] = start[PHI]  # φ is undefined when straight: do not spin it
        return Segment(LinePath(start, goal), limits)

    def stow(self, start: np.ndarray, limits: AxisLimits) -> list[Segment]:
        """Straighten and pull the telescope in first, then tilt to the stowed configuration."""
        stowed = as_config(self.model.stowed)
        mid = start.copy()
        mid[KAPPA] = stowed[KAPPA]
        mid[EXT] = stowed[EXT]
        mid[PHI] = stowed[PHI] if abs(start[KAPPA]) < 1e-9 else start[PHI]
        segs = []
        if np.any(np.abs(mid - start) > 1e-12):
            segs.append(self.line(start, mid, limits))
        segs.append(self.line(mid, stowed, limits))
        return segs

    def solve_tip(self, point_u: Sequence[float], tilt_rad: float | None, extension_m: float | None) -> np.ndarray:
        """The configuration that puts the tip at ``point_u`` in {U} (IK), or LimitError."""
        sol = self.model.ik(np.asarray(point_u, dtype=float), frame="U", tilt_rad=tilt_rad, extension_m=extension_m)
        q = np.array([sol.tilt_rad, sol.extension_m, sol.kappa_per_m, sol.phi_rad], dtype=float)
        if not (sol.error_m <= self.ik_tolerance_m):
            p = ", ".join(f"{x * 1000:.1f}" for x in point_u)
            raise LimitError(
                f"tip target ({p}) mm in {{U}} is not reachable: the best configuration misses it by "
                f"{sol.error_m * 1000:.1f} mm (tolerance {self.ik_tolerance_m * 1000:.1f} mm)"
            )
        return q

    # ------------------------------------------------------------------ insertions

    @property
    def calibrated_solver(self) -> Any:
        """A :class:`~tiltx_mission.kinematics.tip.TipSolver` when the profile is calibrated, else None."""
        if not self.profile.calibrated:
            return None
        if self._solver is None:
            from tiltx_mission.kinematics.tip import TipSolver

            self._solver = TipSolver(self.profile)
        return self._solver

    def cc_tip_frame(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tip position, tip tangent) in {U} of a configuration on constant curvature."""
        T = np.asarray(self.model.fk(q[TILT], q[EXT], q[KAPPA], q[PHI]), dtype=float)
        return T[:3, 3].copy(), T[:3, 2].copy()

    def cartesian_line(self, start: np.ndarray, p0: np.ndarray, p1: np.ndarray, tilt_rad: float) -> SampledPath:
        """The tip along the straight line p0 → p1 in {U} at fixed tilt on constant curvature
        (:func:`~tiltx_mission.manipulator.insertion.cartesian_line`)."""
        return cartesian_line(self.model, self.ik_tolerance_m, start, p0, p1, tilt_rad)

    def calibrated_line(self, start: np.ndarray, distance_m: float, direction_u: np.ndarray | None) -> Any:
        """The calibrated model's line from ``start`` (an
        :class:`~tiltx_mission.kinematics.insertion.InsertionLine`: its tip and tangent at the
        start, its IK at every knot, or the reason it cannot follow it). Statics: seconds of CPU
        on a Pi; a pure function of the profile and its arguments, to run off the event loop."""
        from tiltx_mission.kinematics.insertion import plan_insertion

        return plan_insertion(self.calibrated_solver, start, distance_m, direction_u)

    def line_start_frame(self, start: np.ndarray, line: Any) -> tuple[np.ndarray, np.ndarray]:
        """The tip frame an insertion from ``start`` begins at: the calibrated line's, or (the
        model failed there) constant curvature's."""
        if np.all(np.isfinite(line.start_point_u)) and np.all(np.isfinite(line.start_tangent_u)):
            return line.start_point_u, line.start_tangent_u
        return self.cc_tip_frame(start)

    def along_line(self, start: np.ndarray, line: Any, limits: AxisLimits) -> tuple[Segment, Insertion]:
        """The insert segment along a calibrated line the model follows (``line.ok``), and the
        insertion it makes."""
        path = model_line_path(line)
        ins = Insertion(line.start_point_u, line.end_point_u, float(start[TILT]), path.start.copy(), line)
        return Segment(path, limits, line=line), ins

    def cc_insertion(
        self, start: np.ndarray, distance_m: float, direction_u: np.ndarray | None, limits: AxisLimits
    ) -> tuple[Segment, Insertion]:
        """The insert segment on constant curvature: the tip ``distance_m`` along ``direction_u``
        (unit; the tip tangent when None) at the start's tilt, and the insertion it makes."""
        p0, tangent = self.cc_tip_frame(start)
        d = tangent if direction_u is None else direction_u
        p1 = p0 + distance_m * d
        path = self.cartesian_line(start, p0, p1, float(start[TILT]))
        ins = Insertion(start_point_u=p0, end_point_u=p1, tilt_rad=float(start[TILT]), start_config=start)
        return Segment(path, limits), ins

    def back_out(
        self,
        start: np.ndarray,
        limits: AxisLimits,
        insertions: Sequence[Insertion],
        running: Segment | None = None,
    ) -> tuple[list[Segment], np.ndarray]:
        """Back along every insertion made (last first); returns (segments, end configuration).
        A calibrated-model line is run backwards from where the arm is on it (no IK: its knots);
        a constant-curvature one is solved again from the tip now to the start's tip.
        ``running``: the segment of an insert under way (an insertion the failsafe brakes inside
        is recorded without its line: it is that segment's)."""
        segs: list[Segment] = []
        q = start
        for ins in reversed(insertions):
            line = ins.line
            if (
                line is None
                and running is not None
                and running.line is not None
                and np.array_equal(running.path.start, ins.start_config)
            ):
                line = running.line
            path: SampledPath | None = None
            if line is not None:
                s_q, off = line.progress_of(q)
                if off <= 1e-6:
                    path = model_line_path(line, s_q, 0.0, start=q)
                else:
                    log.warning("retract: the arm is %.3g off the insertion's line: constant curvature back", off)
            if path is None:
                p_now, _ = self.cc_tip_frame(q)
                p_start, _ = self.cc_tip_frame(np.asarray(ins.start_config, dtype=float))
                path = self.cartesian_line(q, p_now, p_start, ins.tilt_rad)
            # the line ends on the recorded start configuration (or one moving no motor from it)
            segs.append(Segment(path, limits))
            q = path.goal
        return segs, q

    # ------------------------------------------------------------------ checking

    def motor_bounds(self, path: Path, n: int = 100) -> ExtraBounds:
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

    def plan(self, name: str, segments: Sequence[Segment]) -> MovePlan:
        """Check every configuration the move would stream (tick resolution) and time each
        segment; a LimitError names the first limit left (and the segment)."""
        out: list[Segment] = []
        for k, seg in enumerate(segments):
            bounds = self.motor_bounds(seg.path)
            traj = Trajectory(seg.path, seg.limits, 0.0, extra=bounds)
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
            out.append(replace(seg, bounds=bounds, duration_est=traj.duration))
        return MovePlan(name, tuple(out))


# ---------------------------------------------------------------------- where the lines come from


def _plan_line(solver: Any, start: np.ndarray, distance_m: float, direction_u: np.ndarray | None) -> Any:
    """In the worker process: the calibrated line from ``start`` on the worker's solver."""
    from tiltx_mission.kinematics.insertion import plan_insertion

    return plan_insertion(solver, start, distance_m, direction_u)


class LineSource:
    """The calibrated lines of the controller's insertions (see the module docstring): the plan's
    when it matches, else planned in the worker process of ``process`` (a
    :class:`~tiltx_mission.kinematics.solver_process.SolverProcess`, the run's, shared with the
    closed-loop tip correction; its owner closes it) or, without one, of its own (made here,
    started on the first such line, ended by :meth:`close`). ``source`` of the last line:
    ``plan`` or ``process``."""

    def __init__(self, planner: MovePlanner, process: SolverProcess | None = None) -> None:
        self._planner = planner
        self._owns_process = process is None
        self.process = process if process is not None else SolverProcess(planner.profile)
        """the worker process the lines the plan has not are planned in"""
        self.source: str | None = None
        self.planned_at_run_time = 0
        """lines the worker process planned (the plan had none for the start)"""

    async def line(
        self, start: np.ndarray, distance_m: float, direction_u: np.ndarray | None, planned: PlannedLine | None
    ) -> Any:
        """The calibrated line from ``start`` (an
        :class:`~tiltx_mission.kinematics.insertion.InsertionLine`)."""
        if planned is not None and planned.matches(start, distance_m, direction_u):
            self.source = "plan"
            return planned.line
        if planned is not None:
            log.info("insert: the arm is not where the plan's line starts: planning the line in a worker process")
        line = await self.process.call(_plan_line, start.copy(), float(distance_m), direction_u)
        self.source = "process"
        self.planned_at_run_time += 1
        return line

    def close(self) -> None:
        """End the worker process if it is this source's own (a shared one is its owner's to
        close); idempotent."""
        if self._owns_process:
            self.process.close()
