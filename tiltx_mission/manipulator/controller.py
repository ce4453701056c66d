"""The manipulator controller: moves in configuration space, streamed to the five servos.

Lifecycle (as in ros2_control): ``await configure()`` (open and configure the bus),
``await activate()`` (torque on, read the present state and adopt it as the commanded state,
start streaming), ``await deactivate()`` (stop streaming, torque off), ``await close()``.

**Moves** are coroutines that return when the move ends (the final commanded
:class:`~tiltx_mission.messages.ArmConfig`). A move is planned and checked as a whole before it
starts: every configuration it would stream (the path at tick resolution) is checked against the
limits, and a violation raises :class:`~tiltx_mission.errors.LimitError` naming the limit —
nothing is written. Speeds: the profile's axis limits × ``speed_factor`` (≤ 1), and no motor
faster than ``motor_speed_margin`` × its profile velocity. Only one move runs at a time
(:class:`ManipulatorBusy` otherwise), except :meth:`~ManipulatorController.emergency_retract`,
which preempts: it brakes the move under way on its path (from the goals that really went out),
backs out of the insertions and stows, at the retract speed. Its brake is on the path of the move
under way, checked with that move, and goes out first; the way back is checked while it brakes,
before any of it is written. ``lockout()`` refuses every move but
that one from then on. ``insert`` moves the tip along a straight line (the calibrated model's on a
calibrated profile), ``retract`` backs out of the insertions made.

``pause()`` brakes to a stop on the path and holds; ``resume()`` continues; ``cancel()`` brakes
and ends the move with :class:`MoveCancelled`.

**Who owns what.** :class:`ManipulatorController` assembles six parts, each the one owner of its
state, and orchestrates them; none of them knows the controller, and none writes another's state
(docs/architecture.md, "Manipulator controller", draws them):

- ``maps`` — :class:`~tiltx_mission.manipulator.maps.ArmMaps`: bus angle ↔ motor angle ↔
  configuration, the servos' names and motion caps (a value, shared by the others);
- ``planner`` — :class:`~tiltx_mission.manipulator.planning.MovePlanner` (pure): every move's
  segments, checked against the limits and timed before it starts (a
  :class:`~tiltx_mission.manipulator.planning.MovePlan`);
- ``streamer`` — :class:`~tiltx_mission.manipulator.streaming.Streamer`, the only part with bus
  I/O: the lifecycle, the loop and its tick (sample, check, map, write, read, judge), the status,
  the active move, the commanded and measured state, the tick listeners;
- ``judge`` — :class:`~tiltx_mission.manipulator.tracking.TrackingJudge`: the tracking
  judgement and what it remembers (the follower under ``--time-scale``, the goals that went out);
- ``faults`` — :class:`~tiltx_mission.manipulator.faults.FaultMonitor`: the fault reason and
  kind, the run of failed bus transactions;
- ``lines`` — :class:`~tiltx_mission.manipulator.planning.LineSource`: the calibrated insertion
  lines, the mission plan's (planned at ``validate`` time) or planned in a worker process, never
  on the event loop's thread nor in a thread beside it (the run's
  :class:`~tiltx_mission.kinematics.solver_process.SolverProcess` when the constructor is given
  one, ``solver_process``: the supervisor's, whose worker the closed-loop tip correction shares).

The controller itself holds the insertions made
(:class:`~tiltx_mission.manipulator.insertion.Insertions`), the failsafe lockout and the state
snapshot's caches. A move: the controller asks the planner for its segments and the plan, hands
the plan to the streamer (``start``; ``preempt`` for the emergency retract) and awaits it. The
exceptions are in :mod:`~tiltx_mission.manipulator.errors`; the servo bus and its owner thread
in :mod:`tiltx_mission.servo.bus`.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from tiltx_mission.clock import Clock, ScaledClock
from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.kinematics.solver_process import SolverProcess
from tiltx_mission.manipulator.errors import ManipulatorBusy, ManipulatorFault, MoveLockedOut
from tiltx_mission.manipulator.faults import FaultMonitor
from tiltx_mission.manipulator.insertion import Insertion, Insertions, PlannedLine
from tiltx_mission.manipulator.maps import ArmMaps, arm_config, as_config, log
from tiltx_mission.manipulator.planning import LineSource, MovePlan, MovePlanner, Segment
from tiltx_mission.manipulator.streaming import Streamer, TickRecord
from tiltx_mission.manipulator.tracking import TrackingJudge
from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT, shortest_phi
from tiltx_mission.messages import ArmConfig, ManipulatorState, MoveStatus, ServoState
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile
from tiltx_mission.servo.bus import ServoBus


def _quat_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation matrix (Hamilton, rotating child into parent), w ≥ 0."""
    m = r
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


class ManipulatorController:
    """Streams configuration-space moves to the servos; see the module docstring."""

    def __init__(
        self,
        bus: ServoBus,
        model: Any,
        profile: HardwareProfile,
        clock: Clock | None = None,
        rate_hz: float = 100.0,
        *,
        idle_rate_hz: float | None = 25.0,
        bus_error_ticks: int = 3,
        motor_speed_margin: float = 0.9,
        ik_tolerance_m: float = 1e-3,
        stow_tolerance: tuple[float, float, float] = (math.radians(1.0), 1e-3, 0.05),
        solver_process: SolverProcess | None = None,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        self.bus = bus
        self.model = model
        self.profile = profile
        self.clock: Clock = clock if clock is not None else ScaledClock(1.0)
        self.rate_hz = float(rate_hz)
        scale = float(getattr(self.clock, "scale", 1.0))  # clock seconds per wall second
        period_s = scale / self.rate_hz  # mission-clock seconds per tick (the rate is of wall time)
        # between moves the loop ticks at idle_rate_hz (default 25 Hz: it still feeds the servos'
        # bus watchdog and watches them); a move wakes it at once and streams at rate_hz
        idle = self.rate_hz if not idle_rate_hz else min(float(idle_rate_hz), self.rate_hz)
        self.bus_error_ticks = int(bus_error_ticks)
        self.motor_speed_margin = float(motor_speed_margin)
        self.ik_tolerance_m = float(ik_tolerance_m)
        self.stow_tolerance = stow_tolerance
        self.configuration_tolerance_rad = math.radians(profile.limits.tracking_error_deg)
        """How far the present motor angles may be from a configuration at activation."""
        self.tracking_limit_rad = self.configuration_tolerance_rad
        """The profile's tracking limit, as written, at every time scale (see ``TrackingJudge``)."""
        self.scaled_tracking = scale != 1.0
        """Under ``--time-scale X`` (simulators only) a tick is X times longer in mission time, so
        "the previous goal" is X times farther from where the servos may be, and a wall-clock
        hiccup of the simulation (the GIL, a loaded machine) costs X times more mission time:
        there a servo is also judged against where a healthy servo could be (``Follower``), and
        the smaller of the two errors counts. At X = 1 (hardware) only the previous goal counts."""

        self.maps = ArmMaps.from_profile(profile, model)
        """Bus ↔ motor ↔ configuration (a value, shared by every part that maps or names a servo)."""
        self.ids: tuple[int, ...] = self.maps.ids
        vmax, amax = self.maps.motor_vmax_rad_s, self.maps.motor_amax_rad_s2
        # A servo with a Profile Acceleration A re-plans a trapezoid to every new goal, so it follows
        # a goal moving at speed v with a steady lag of v²/2A. Keep that lag within half the tracking
        # limit: v ≤ √(A · limit). (Streaming wants A = 0, "unlimited": the host shapes the motion.)
        lag_cap = np.sqrt(amax * self.tracking_limit_rad)
        self.motor_speed_cap_rad_s = np.minimum(self.motor_speed_margin * vmax, lag_cap)
        self.motor_accel_cap_rad_s2 = self.motor_speed_margin * amax
        self.planner = MovePlanner(
            self.maps,
            profile,
            period_s=period_s,
            motor_speed_cap_rad_s=self.motor_speed_cap_rad_s,
            motor_accel_cap_rad_s2=self.motor_accel_cap_rad_s2,
            ik_tolerance_m=self.ik_tolerance_m,
        )
        """Plans and checks moves (pure: it returns them)."""
        self.lines = LineSource(self.planner, solver_process)
        """The calibrated insertion lines: the plan's, or planned in a worker process
        (``solver_process``'s, the run's, when given: its owner closes it; else the controller's
        own, ended by :meth:`close`)."""
        self.judge = TrackingJudge(
            self.ids,
            self.tracking_limit_rad,
            period_s,
            # the follower's speed: each servo's Profile Velocity (0 = its no-load speed, ~103 rev/min)
            np.where(vmax > 0, vmax, 103.0 * 2 * math.pi / 60.0),
            scaled=self.scaled_tracking,
            at_monotonic=getattr(self.clock, "at_monotonic", None),
        )
        """The tracking judgement and its memory (the follower, the goals that went out)."""
        self.faults = FaultMonitor(self.bus_error_ticks, self._fault_entered)
        """The fault state (reason, kind, failed bus transactions in a row)."""
        self.streamer = Streamer(
            bus,
            self.clock,
            self.maps,
            self.judge,
            self.faults,
            rate_hz=self.rate_hz,
            period_s=period_s,
            idle_period_s=scale / idle,
            configuration_tolerance_rad=self.configuration_tolerance_rad,
        )
        """The bus I/O, the loop, the status and the active move."""
        self._insertions = Insertions()  # the insertions made, the calibrated tip frames remembered
        self._lockout: str | None = None  # set once by a failsafe: only emergency_retract moves
        self._rest_retract: tuple[np.ndarray, tuple[Insertion, ...], MovePlan] | None = None
        """The emergency retract from where the last move came to rest (its start, the insertions
        it backs out of, its checked plan): planned when the move ended, so a failsafe while the
        arm rests out of stow plans nothing before its first goal."""
        self._state_cache: tuple[tuple[Any, ...], ManipulatorState] | None = None
        self._meas_cache: (
            tuple[bytes, ArmConfig, tuple[float, float, float], tuple[float, float, float, float]] | None
        ) = None
        self.on_fault: Callable[[str, str], None] | None = None
        """Called with (kind, reason) when the controller enters a fault (from its tick: keep it
        short). The supervisor uses it to run its safety rules at once."""

    def _fault_entered(self, kind: str, reason: str) -> None:
        if self.on_fault is not None:
            self.on_fault(kind, reason)

    # ------------------------------------------------------------------ lifecycle

    async def configure(self) -> None:
        await self.streamer.configure()

    async def activate(self) -> None:
        """Torque on, adopt the present state as the commanded state, start streaming."""
        await self.streamer.activate()

    async def deactivate(self, torque_off: bool = True) -> None:
        """Stop streaming (a running move is cancelled) and, by default, turn torque off."""
        await self.streamer.deactivate(torque_off)

    async def close(self) -> None:
        try:
            await self.streamer.close()
        finally:
            self.lines.close()

    async def __aenter__(self) -> ManipulatorController:
        await self.activate()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ the stream's figures

    @property
    def period_s(self) -> float:
        """Mission-clock seconds per tick (the tick rate itself is ``rate_hz`` of wall time)."""
        return self.streamer.period_s

    @property
    def idle_period_s(self) -> float:
        """Mission-clock seconds per tick between moves (``idle_rate_hz`` of wall time)."""
        return self.streamer.idle_period_s

    @property
    def batch_wall_s(self) -> float:
        """Ticks per bus job while a move streams, in wall seconds."""
        return self.streamer.batch_wall_s

    @property
    def idle_batch_wall_s(self) -> float:
        return self.streamer.idle_batch_wall_s

    @property
    def max_step_periods(self) -> float:
        """One tick never advances the trajectory time by more than this many periods."""
        return self.streamer.max_step_periods

    @property
    def tick_count(self) -> int:
        return self.streamer.tick_count

    @property
    def overruns(self) -> int:
        """A move's ticks whose goals went out more than a period after their time."""
        return self.streamer.overruns

    @property
    def last_goal_time(self) -> float | None:
        """Clock time at which the last goals went out on the bus (when the bus and clock tell)."""
        return self.streamer.last_goal_time

    @property
    def last_tick_time(self) -> float | None:
        return self.streamer.last_tick_time

    def move_time(self) -> float:
        """Time on the trajectory time base at the last tick that went out."""
        return self.streamer.move_time()

    def add_listener(self, callback: Callable[[TickRecord], None]) -> Callable[[], None]:
        """Call ``callback(tick)`` after every tick (in the streaming task: keep it short).
        Returns a function that removes the listener."""
        return self.streamer.add_listener(callback)

    async def wait_ticks(self, n: int = 1) -> None:
        """Wait until ``n`` more ticks have run."""
        await self.streamer.wait_ticks(n)

    # ------------------------------------------------------------------ state

    @property
    def active(self) -> bool:
        return self.streamer.active

    @property
    def status(self) -> MoveStatus:
        return self.streamer.status

    @property
    def fault(self) -> str | None:
        return self.faults.reason

    @property
    def fault_kind(self) -> str | None:
        """missing, hardware, torque, bus, tracking, limit or internal (None without a fault)."""
        return self.faults.kind

    @property
    def commanded(self) -> ArmConfig | None:
        q = self.streamer.commanded_q
        return None if q is None else arm_config(q)

    @property
    def measured(self) -> ArmConfig | None:
        meas = self.streamer.measured_motors
        if meas is None:
            return None
        return arm_config(self.maps.motors_to_config(meas))

    @property
    def is_stowed(self) -> bool:
        """At rest at ``model.stowed`` (commanded within ``stow_tolerance`` of tilt, extension,
        curvature; the measured motors within the tracking limit of the commanded ones)."""
        s = self.streamer
        q = s.commanded_q
        if q is None or s.move_name is not None or s.status not in (MoveStatus.idle, MoveStatus.holding):
            return False
        st = as_config(self.model.stowed)
        d = np.abs(q - st)
        tol = self.stow_tolerance
        if d[TILT] > tol[0] or d[EXT] > tol[1] or d[KAPPA] > tol[2]:
            return False
        err = s.tracking_error
        return not (err is None or err > self.tracking_limit_rad)

    def state(self) -> ManipulatorState:
        """A snapshot for the supervisor and the dashboard (built once per tick and state change:
        the safety monitor, the log and the link all ask for it)."""
        s = self.streamer
        key = (s.tick_count, s.status, s.move_name, self.faults.reason, s.move_progress)
        if self._state_cache is not None and self._state_cache[0] == key:
            return self._state_cache[1]
        st = self._build_state()
        self._state_cache = (key, st)
        return st

    def _build_state(self) -> ManipulatorState:
        s = self.streamer
        t = self.clock.now()
        meas, goals, readings = s.measured_motors, s.goals, s.readings
        meas_cfg = None
        tip_p = None
        tip_q = None
        if meas is not None:
            # the arm at rest reads the same angles tick after tick: its kinematics once
            key = meas.tobytes()
            if self._meas_cache is None or self._meas_cache[0] != key:
                mq = self.maps.motors_to_config(meas)
                T = np.asarray(self.model.fk(mq[TILT], mq[EXT], mq[KAPPA], mq[PHI]), dtype=float)
                tip = (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
                self._meas_cache = (key, arm_config(mq), tip, _quat_from_matrix(T[:3, :3]))
            _, meas_cfg, tip_p, tip_q = self._meas_cache
        # Validated constructors: pydantic-core validates these small models faster than
        # ``model_construct`` builds them (its Python loop over the fields), and checks them too.
        servos = []
        for k, (role, sid) in enumerate(zip(SERVO_ROLES, self.ids, strict=True)):
            r = readings.get(sid)
            goal = None if goals is None else float(goals[k])
            if r is None or not s.online(sid):
                servos.append(ServoState(role=role, id=sid, online=False, goal_position_rad=goal))
            else:
                servos.append(
                    ServoState(
                        role=role,
                        id=sid,
                        online=True,
                        position_rad=r.position_rad,
                        velocity_rad_s=r.velocity_rad_s,
                        current_a=r.current_a,
                        temperature_c=r.temperature_c,
                        voltage_v=r.voltage_v,
                        hardware_error=r.hardware_error,
                        alert=r.alert,
                        moving=r.moving,
                        torque_enabled=r.torque_enabled
                        if r.torque_enabled is not None
                        else (s.active and not r.hardware_error),
                        goal_position_rad=goal,
                    )
                )
        return ManipulatorState(
            t_s=t,
            status=s.status,
            move=s.move_name,
            move_progress=s.move_progress,
            commanded=self.commanded,
            measured=meas_cfg,
            measured_t_s=s.readings_time if meas_cfg is not None else None,
            tip_position_u_m=tip_p,
            tip_q_u=tip_q,
            tracking_error_rad=s.tracking_error,
            fault=self.faults.reason,
            fault_kind=self.faults.kind,
            servos=servos,
            stowed=self.is_stowed,
        )

    # ------------------------------------------------------------------ faults

    def clear_fault(self) -> None:
        """Leave the fault state (after the cause is gone): the last safe goal stays commanded.
        Refused while the last read still shows a hardware error or a missing servo."""
        self.streamer.clear_fault()

    async def reset_faults(self, reboot: bool = True) -> list[int]:
        """Recover from a servo fault: reboot every servo that reports a hardware error (the bus
        restores its multi-turn position), turn its torque back on, and leave the fault state
        holding the last safe goal. Returns the rebooted ids. Raises ManipulatorFault if a servo
        is still missing or still in error afterwards."""
        # while the servo reboots, the failsafe's retract from where the arm holds is planned
        rebooted = await self.streamer.reboot_faulted(self._plan_retract_at_rest) if reboot else []
        if self.streamer.active and not rebooted:
            await self.streamer.wait_ticks(2)  # fresh readings (a reboot reads them itself, at once)
        if self.streamer.status == MoveStatus.fault:
            self.streamer.clear_fault()
        return rebooted

    # ------------------------------------------------------------------ pause / resume / cancel

    def pause(self) -> bool:
        """Brake the current move to a stop and hold it there. False when nothing is moving (or
        the move is the emergency retract, which does not pause)."""
        return self.streamer.pause()

    def resume(self) -> bool:
        """Continue a paused move. False when nothing is paused."""
        return self.streamer.resume()

    def cancel(self, reason: str = "cancelled") -> bool:
        """Brake to a stop and end the move with MoveCancelled. False when nothing is moving."""
        return self.streamer.cancel(reason)

    # ------------------------------------------------------------------ moves

    async def move_to(self, config: ArmConfig | Sequence[float], speed_factor: float = 1.0) -> ArmConfig:
        """Straight line in configuration space to ``config``."""
        start = self.streamer.current()
        self._insertions.forget()
        seg = self.planner.line(start, as_config(config), self.planner.limits(speed_factor))
        return await self._run_move("move_to", [seg])

    async def tilt(self, tilt_rad: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self.streamer.current()
        goal = start.copy()
        goal[TILT] = tilt_rad
        self._insertions.forget()
        return await self._run_move("tilt", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def extend(self, extension_m: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self.streamer.current()
        goal = start.copy()
        goal[EXT] = extension_m
        self._insertions.forget()
        return await self._run_move("extend", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def bend(self, kappa_per_m: float, phi_rad: float, speed_factor: float = 1.0) -> ArmConfig:
        start = self.streamer.current()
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
        start = self.streamer.current()
        goal = self.planner.solve_tip(point_u, tilt_rad, extension_m)
        self._insertions.forget()
        return await self._run_move("tip_target", [self.planner.line(start, goal, self.planner.limits(speed_factor))])

    async def stow(self, speed_factor: float = 1.0) -> ArmConfig:
        """To ``model.stowed``: straighten and retract the telescope, then tilt."""
        start = self.streamer.current()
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
        q = self.streamer.current() if q is None else np.asarray(q, dtype=float)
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
        self,
        distance_m: float,
        direction_u: Sequence[float] | None = None,
        speed_factor: float = 1.0,
        planned: PlannedLine | None = None,
    ) -> ArmConfig:
        """Move the tip ``distance_m`` along a straight line (the current tip tangent by default,
        or ``direction_u`` in {U}) at constant tilt; ``retract()`` undoes it along the same line.

        On a calibrated profile the line is the calibrated model's (its tip and tangent at the
        start, its IK at every knot: :mod:`tiltx_mission.kinematics.insertion`): ``planned``, the
        mission plan's line, when the arm starts where it was planned from, else planned in a
        worker process (:class:`~tiltx_mission.manipulator.planning.LineSource`); when that model cannot follow it (reach, a limit, statics) the constant-curvature
        line is used and the reason logged (:attr:`last_insertion_model`). On constant curvature
        each tick is an IK solution (closed form)."""
        start = self.streamer.current()
        limits = self.planner.limits(speed_factor)
        d = None
        if direction_u is not None:
            d = np.asarray(direction_u, dtype=float)
            nd = float(np.linalg.norm(d))
            if not nd > 0:
                raise UserError("insert: direction_u must be a non-zero vector")
            d = d / nd
        if self.planner.calibrated_solver is not None:
            if self.streamer.move_name is not None:
                raise ManipulatorBusy(f"cannot start 'insert': move '{self.streamer.move_name}' is running")
            line = await self.lines.line(start, distance_m, d, planned)
            if self._lockout is not None:
                raise MoveLockedOut(f"cannot start 'insert': {self._lockout}")
            cmd = self.streamer.commanded_q
            if self.streamer.move_name is not None or cmd is None or not np.array_equal(cmd, start):
                raise ManipulatorBusy("cannot start 'insert': the arm moved while its line was planned")
            # the failsafe's lookup of this frame must not solve statics
            self._insertions.remember(start, *self.planner.line_start_frame(start, line))
            if line.ok:
                seg, ins = self.planner.along_line(start, line, limits)
                self._insertions.remember(seg.path.start, line.start_point_u, line.start_tangent_u)
                self._insertions.followed("physical", None)
                return await self._run_move(
                    "insert", [seg], on_complete=self._insertions.adder(ins), on_abort=self._insertions.part_adder(ins)
                )
            self._insertions.followed("constant_curvature", line.reason)
            log.warning("insert: the constant-curvature line is used (the fallback): %s", line.reason)
        seg, ins = self.planner.cc_insertion(start, distance_m, d, limits)
        return await self._run_move(
            "insert", [seg], on_complete=self._insertions.adder(ins), on_abort=self._insertions.part_adder(ins)
        )

    async def retract(self, speed_factor: float = 1.0) -> ArmConfig:
        """Undo the insertion(s): back along the line(s), then bending to 0 (tilt, extension kept)."""
        start = self.streamer.current()
        limits = self.planner.limits(speed_factor)
        segs, q = self.planner.back_out(start, limits, self._insertions.made, self._running_insert())
        straight = q.copy()
        straight[KAPPA] = 0.0
        segs.append(self.planner.line(q, straight, limits))
        return await self._run_move("retract", segs, on_complete=self._insertions.forget)

    def _running_insert(self) -> Segment | None:
        """The segment of an insert under way (None when the active move is no insert)."""
        return self.streamer.running_segment if self.streamer.move_name == "insert" else None

    # ------------------------------------------------------------------ running a move

    async def _run_move(
        self,
        name: str,
        segments: list[Segment],
        *,
        on_complete: Callable[[], None] | None = None,
        on_abort: Callable[[], None] | None = None,
    ) -> ArmConfig:
        """Check the move may start, check its plan (nothing is written when either fails), stream it."""
        if self._lockout is not None:
            raise MoveLockedOut(f"cannot start '{name}': {self._lockout}")
        self.streamer.check_start(name)
        plan = self.planner.plan(name, segments)
        self._rest_retract = None
        final = await self.streamer.start(plan, on_complete, on_abort)
        self._plan_retract_at_rest()
        return final

    def _plan_retract_at_rest(self) -> None:
        """Plan and check the emergency retract from where the arm now rests (a move ended; a
        faulted servo reboots), for a failsafe that comes before the next move, or retracts after
        the reboot (see ``_rest_retract``)."""
        start = self.streamer.commanded_q
        if start is None or self.streamer.move_name is not None or self.is_stowed:
            return
        made = self._insertions.made
        try:
            plan = self._retract_plan(start, made, None)
        except LimitError:
            return  # (planned again when it is needed: refused then, with the reason)
        except Exception:  # (the move itself succeeded: never fail it for this)
            log.exception("planning the emergency retract from rest failed")
            return
        self._rest_retract = (start.copy(), made, plan)

    def _retract_plan(self, start: np.ndarray, made: tuple[Insertion, ...], running: Segment | None) -> MovePlan:
        """The emergency retract's way back from ``start``: out of the insertions ``made`` (the
        ``running`` one first) and to the stow, at the retract speed; planned and checked
        (LimitError)."""
        limits = self.planner.limits(self.profile.limits.retract_speed_factor, allow_faster=True)
        back, q = self.planner.back_out(start, limits, made, running)
        return self.planner.plan("emergency_retract", back + self.planner.stow(q, limits))

    async def emergency_retract(self) -> ArmConfig:
        """The failsafe: cancel the current move (braking on its path), back out of any insertion,
        and stow — all at ``limits.retract_speed_factor`` × the normal limits, with the tendons
        compensated every tick as always. Refused (ManipulatorFault) while a servo is missing or
        in hardware error; allowed after a tracking-error or limit fault, which it clears.

        Its first goals go out on the next bus batch: the brake, from the goals that really went
        out (the batch under way is ended first), on the path of the move under way, which was
        checked when that move was planned. The way back and the stow are planned and checked
        while it brakes (:meth:`Streamer.preempt`'s ``rest``, once the first brake goal is on the
        bus): until then the move holds where the brake ends; if they fail their check, nothing
        of them is sent, the move ends at rest there and the controller faults (``limit``: the
        awaitable raises ManipulatorFault). With no move under way there is nothing to brake:
        the retract is planned and checked before its first goal — unless the arm rests where the
        last move left it: its retract was planned and checked when that move ended. After a
        tracking fault the retract starts where the arm was last read: the batch holding the
        goals is ended first (its ticks taken in), then the commanded state becomes that reading."""
        if not self.streamer.active:
            raise ManipulatorBusy("emergency retract: the controller is not active")
        joined = self._retract_under_way()
        if joined is not None:
            return await joined  # already retracting: join it
        adopting = self.status == MoveStatus.fault and self.faults.kind == "tracking"
        if (self.streamer.move_name is not None or adopting) and self.streamer.batch_running:
            # plan from the ticks that went out: stop the batch under way and wait for its end
            # (after a tracking fault: the held goals went out until now, the arm is where the
            # last of those ticks read it)
            await self.streamer.end_batch()
            joined = self._retract_under_way()
            if joined is not None:
                return await joined
        if self.status == MoveStatus.fault:
            problem = self.streamer.servo_problem()
            if problem is None and self.faults.bus_errors:
                problem = "the last bus transaction failed"
            if problem is not None:
                raise ManipulatorFault(f"emergency retract refused: {problem} (fault: {self.faults.reason})")
            if self.faults.kind == "tracking":
                self.streamer.adopt_measured()  # the arm is where it was read, not where it was told to be
            self.streamer.clear_fault()
        factor = self.profile.limits.retract_speed_factor
        t = self.streamer.move_time()
        start = self.streamer.current()
        running = self._running_insert()
        # brake harder only where the servos can follow (no finite Profile Acceleration)
        braking = self.streamer.brake(t, factor if bool(np.all(np.isinf(self.maps.motor_amax_rad_s2))) else 1.0)
        if braking is None:
            ready = self._rest_retract
            if (
                ready is not None
                and running is None
                and np.array_equal(ready[0], start)
                and ready[1] == self._insertions.made  # (the same Insertion objects)
            ):
                plan = ready[2]  # planned and checked when the arm came to rest here
            else:
                plan = self._retract_plan(start, self._insertions.made, running)
            return await self.streamer.preempt(plan, self._insertions.forget, None, "preempted by emergency_retract")
        brake = Segment(
            braking.path,
            braking.limits,
            finish_on_stop=True,
            bounds=braking.extra,
            duration_est=max(0.0, braking.t_end - t),
        )
        if running is not None:
            # braking inside an insertion: it counts as one to back out of
            p0, _ = self.tip_frame(braking.path.start)
            q0 = braking.path.start
            self._insertions.add(Insertion(p0, p0, float(q0[TILT]), q0.copy()))
        made = self._insertions.made

        def way_back() -> tuple[Segment, ...]:
            # from where the brake comes to rest (on an IK line a solve: after the first goal);
            # checks the new part only (the braking segment stays on the already checked path)
            return self._retract_plan(braking.sample(braking.t_end).q, made, running).segments

        return await self.streamer.preempt(
            MovePlan("emergency_retract", (brake,)),
            self._insertions.forget,
            braking,
            "preempted by emergency_retract",
            rest=way_back,
        )

    def _retract_under_way(self) -> asyncio.Future[ArmConfig] | None:
        fut = self.streamer.move_future
        return asyncio.shield(fut) if fut is not None and self.streamer.move_name == "emergency_retract" else None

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
