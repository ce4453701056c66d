"""The streamer: the one part with bus I/O, and the one owner of the status and the active move.

:class:`Streamer` owns the lifecycle (``configure``/``activate``/``deactivate``/``close``: the
bus opened, the present state adopted, torque), the status (what the stream does — disabled,
idle, moving, paused — shown as ``fault`` while the :class:`~tiltx_mission.manipulator.faults.FaultMonitor`
has one), the active move (an :class:`ActiveMove`: a :class:`~tiltx_mission.manipulator.planning.MovePlan`
as it runs; ``start``, ``preempt``, ``pause``/``resume``/``cancel``), the commanded state (what
went out) and the measured one (what was read), the trajectory time base, the tick listeners
and waiters. Others ask it through queries (``status``, ``move_name``, ``commanded_q``,
``measured_motors``, ``readings`` …) and change it only through its methods. It holds the maps,
the tracking judge and the fault monitor and calls them; none of them calls it.

As ros2_controllers' ``JointTrajectoryController::update()`` does, one step
(:meth:`Streamer.update`, a batch of ticks) reads, samples, checks, writes: the trajectory
sampling has no I/O (:class:`ActiveMove`, :mod:`~tiltx_mission.manipulator.trajectory`), the
checks are the judge's and the fault monitor's (pure but for their own memory), and the bus is
behind its own interface (:class:`~tiltx_mission.servo.bus.ServoBus`).

**The streaming loop.** While active, one task ticks at ``rate_hz`` of *wall-clock* time: under
``--time-scale X`` (simulators only) each tick covers X/rate_hz seconds of mission time, because
the bus and the emulator cannot carry more transactions per wall second (at 1 Mbaud about 330);
the moves then keep their mission-time duration and run X times faster (the emulated servos
move X times faster too). The tracking limit stays the profile's, but a wall-clock hiccup
costs X times more mission time, so there a servo is also judged against where a healthy servo
could be (``tracking.Follower``), and after a bus watchdog trip (the host held up for longer than the
watchdog) against where it could have stopped. On hardware X = 1 and nothing changes. Between moves the
loop ticks at ``idle_rate_hz`` (25 Hz: it still feeds the bus watchdog and watches the servos).

**Batches.** The ticks go to the bus a batch at a time (``batch_wall_s``, 100 ms: ten ticks at
100 Hz; ``idle_batch_wall_s`` between moves): the loop samples the batch's configurations, maps
and checks them in one vectorised call, and hands the batch to the bus as one job
(``ServoBus.start_stream``). The bus's owner thread waits for each tick's time itself and writes
and reads; the event loop wakes once per batch, not twice per tick (here that took the
supervisor from about 11 % of a core to about 7 % while the arm moves). Nothing waits for a
batch to end that must not: a
batch ends early, before its next cycle, when its readings show something to act on (a hardware
error or alert, torque off, a tripped bus watchdog, a servo farther from its goal than the
tracking limit: ``TrackingJudge.stop_check``, run on the bus thread), when a cycle fails, when the bus
thread finds a cycle's time gone by more than half a period (after a stall: sending the late
ticks back to back would make the goals run ahead of the servos; the next batch is planned from
then, the move time advancing by at most ``max_step_periods``), and when the
streamer is told something new (``_interrupt``: a move starts, ``pause``/``resume``/``cancel``,
``preempt``; the controller's ``emergency_retract`` first waits for the batch under way to end,
``end_batch``, so that it brakes from the goals that really went out; its way back is the move's
``rest``, planned once the brake's first goal is on the bus: ``preempt``). A batch also ends with the tick at its segment's end, so a
move ends — and the next segment starts — on time. Then each tick that went out is finished in
order, as if it had been streamed alone. Each tick, in this order:

1. sample the active move's trajectory at the trajectory time → the commanded configuration
   ``(tilt, extension, κ, φ)``. The trajectory time is the clock's time, except that one tick
   never advances it by more than ``max_step_periods`` (2) periods: a late tick (a loaded
   machine, a slow bus transaction) slows the move down instead of making the goal jump;
2. check it against the profile limits and 3. map it to all five motor angles through the
   actuator map, both from one evaluation of the tendon map (``ArmModel.motors_within_limits``:
   ``within_limits`` and ``config_to_motors`` in one). A configuration outside the limits is
   never sent — the move faults (naming the limit, ``limit_violations``) and the last safe goal
   is held. The actuator map runs on every tick, so a tilt or extension move compensates the
   three tendons **on every tick**; apply each axis' zero
   offset and direction (profile ``servos.<role>``): ``bus_rad = direction·q + zero_offset_ticks·2π/4096``;
4. ONE sync write of the goals of all five servos (the goal recorder / listeners see exactly
   this), at the tick's time, and
5. ONE state read right after it, both on the bus's owner thread (part of the batch's job);
   compute the measured
   configuration (``motors_to_config``), the tip pose (FK of the measured angles, when a state is
   asked for) and the tracking error per motor: the goal of the *previous* tick minus the angle
   read back (the goal written a moment ago cannot have been reached within the
   same transaction; the previous one had a whole period — after a tick that came early, the
   goal before it: ``tracking.tracking_reference``);
6. faults: a servo hardware error or alert bit, a missing servo, a bus error that persists for
   ``bus_error_ticks`` ticks in a row, or a tracking error above ``limits.tracking_error_deg``
   stops the move, holds the last safe goal (it keeps being written, which also keeps the servos'
   bus watchdog fed) and records the reason. The move's awaitable raises :class:`ManipulatorFault`.

The bus's side (the owner thread that paces a batch's cycles) is
:meth:`tiltx_mission.servo.bus.ServoBus.start_stream`; the tracking judgement is in
:mod:`~tiltx_mission.manipulator.tracking`, the fault checks in
:mod:`~tiltx_mission.manipulator.faults`, how a move is planned and checked in
:mod:`~tiltx_mission.manipulator.planning`. Also here: :class:`TickRecord` (what one tick did,
for the listeners), :class:`GoalRecorder`, and the time-scale bound (``MAX_TIME_SCALE``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltx_mission.clock import Clock
from tiltx_mission.errors import LimitError
from tiltx_mission.manipulator.errors import ManipulatorBusy, ManipulatorFault, MoveCancelled
from tiltx_mission.manipulator.faults import FaultMonitor, hardware_reason, reading_fault, servo_problem
from tiltx_mission.manipulator.maps import ArmMaps, arm_config, log
from tiltx_mission.manipulator.planning import MovePlan, Segment
from tiltx_mission.manipulator.tracking import TrackingJudge
from tiltx_mission.manipulator.trajectory import Trajectory
from tiltx_mission.messages import ArmConfig, MoveStatus
from tiltx_mission.profile import SERVO_ROLES
from tiltx_mission.servo.bus import BusError, ServoBus, ServoHardwareError, ServoMissing, ServoReading

MAX_TIME_SCALE = 50.0
"""The highest ``--time-scale`` supported (simulators only). Measured (``python
benchmarks/bench_supervisor.py --only scales``): every shipped mission completes with its scale-1
step sequence at 50, on this 2-core machine quiet and with a CPU hog beside it
(docs/manipulator.md, "Time scale"). Above it the simulated vehicle falls behind the mission
clock by construction (its loop integrates at most 1 s of its time per 20 ms tick), and a
servo tick (100 Hz of wall time) would cover more than half a second of mission."""
TIME_SCALE_LIMIT_REASON = (
    f"the simulators hold up to {MAX_TIME_SCALE:g} (measured, docs/manipulator.md 'Time scale'); above it the "
    "simulated vehicle falls behind the mission clock"
)


@dataclass(frozen=True)
class TickRecord:
    """What one tick did. ``goals_rad`` are the five bus goals (motor radians with zero offsets,
    bus order ``SERVO_ROLES``) exactly as written; ``t_s`` is the clock time at which they went out
    on the bus (``ServoBus.last_goal_write_s``; the tick's start when the bus or clock cannot tell);
    ``move`` the move they were sampled from (None while holding)."""

    index: int
    t_s: float  # clock time at which the goals went out (tick start if the write failed)
    tick_t_s: float  # clock time at the start of the tick
    move_t_s: float  # the trajectory time the commanded configuration was sampled at
    goals_rad: tuple[float, ...]
    commanded: tuple[float, float, float, float]
    motors_commanded: tuple[float, ...]  # axis frame (before offsets/directions)
    motors_measured: tuple[float, ...] | None
    tracking_error_rad: float | None
    status: MoveStatus
    move: str | None
    fault: str | None


class GoalRecorder:
    """A listener that keeps every tick's written goals: ``records`` is a list of TickRecord.
    Attach with ``controller.add_listener(recorder)``."""

    def __init__(self) -> None:
        self.records: list[TickRecord] = []

    def __call__(self, tick: TickRecord) -> None:
        self.records.append(tick)

    def times(self) -> np.ndarray:
        return np.array([r.t_s for r in self.records])

    def goals(self) -> np.ndarray:
        return np.array([r.goals_rad for r in self.records])


@dataclass
class _Tick:
    """One planned tick of a batch (see ``Streamer._plan_batch``)."""

    t_clock: float  # when its goals go out (clock time)
    t_move: float  # the trajectory time they were sampled at
    move: str | None  # the move they come from (None: holding)
    cmd: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (configuration, motors, bus goals)
    done: bool = False  # the move's last goal
    stopped_for_end: bool = False  # a cancelled move came to rest
    paused_at_rest: bool = False
    progress: float | None = None
    violation: str | None = None  # the goal would leave the limits: hold, and fault
    undo: tuple[int, Trajectory | None] | None = None  # (segment index, next segment's trajectory) before
    out: np.ndarray | None = None  # the bus goals its cycle writes (``cmd``'s, or the ones it holds)


class ActiveMove:
    """A :class:`~tiltx_mission.manipulator.planning.MovePlan` as it runs: the segment under way,
    each segment's trajectory (timed when it starts), pause and cancel, and the awaitable the
    move's caller waits on. The streamer owns the one active move; the move changes only itself."""

    def __init__(
        self,
        plan: MovePlan,
        future: asyncio.Future[ArmConfig],
        on_complete: Callable[[], None] | None = None,
        first: Trajectory | None = None,
        rest: Callable[[], Sequence[Segment]] | None = None,
        on_abort: Callable[[], None] | None = None,
    ) -> None:
        self.name = plan.name
        self.segments = plan.segments
        self.rest = rest
        """The move's further segments, still to be planned (see :meth:`Streamer.preempt`):
        meanwhile the move holds at the end of ``segments`` and does not end there."""
        self.holding = False
        """A tick was sampled holding for the rest."""
        self.fault_at_stop: str | None = None
        """The rest failed its check: the move faults (this reason) once it has come to rest."""
        self.future = future
        self.on_complete = on_complete
        self.on_abort = on_abort
        """Called when the move ends any other way (a fault, a cancel, a preemption), at once."""
        self.trajs: list[Trajectory | None] = [None] * len(plan.segments)
        """Each segment's trajectory once it has started (``first``: the first one's, already
        running: the braking of a preempted move)."""
        if first is not None:
            self.trajs[0] = first
        self.index = 0
        self.paused = False
        self.cancelling = False
        self.cancel_reason = "cancelled"
        self._total = sum(s.duration_est for s in plan.segments) or 1.0

    @property
    def segment(self) -> Segment:
        return self.segments[self.index]

    @property
    def trajectory(self) -> Trajectory | None:
        """The running segment's trajectory (None before it starts)."""
        return self.trajs[self.index]

    def sample(self, t: float) -> tuple[np.ndarray, bool, bool, bool, float]:
        """Commanded configuration at t: (q, move finished, stopped because of a cancel, at rest
        because paused, progress 0..1). A segment that ends at t hands over to the next one."""
        while True:
            seg = self.segments[self.index]
            traj = self.trajs[self.index]
            if traj is None:
                traj = self.trajs[self.index] = seg.trajectory(t)
            if self.paused and not traj.paused:
                traj.pause(t)
            smp = traj.sample(t)
            seg_done = smp.done or (seg.finish_on_stop and smp.stopped)
            before = sum(s.duration_est for s in self.segments[: self.index])
            progress = min(1.0, (before + smp.s * seg.duration_est) / self._total)
            if self.cancelling and smp.stopped:
                return smp.q, False, True, False, progress
            if not seg_done or self.paused:
                return smp.q, False, False, bool(self.paused and smp.stopped), progress
            if self.index + 1 >= len(self.segments):
                if self.rest is not None:  # the rest is being planned: hold where this segment ended
                    self.holding = True
                    return smp.q, False, False, False, progress
                return smp.q, True, False, False, 1.0
            # next segment starts from here, now
            self.index += 1
            nxt = self.trajs[self.index] = self.segments[self.index].trajectory(t)
            if self.paused:
                nxt.pause(t)

    def extend(self, segments: Sequence[Segment]) -> None:
        """The rest of the move (checked): run after the segments it has."""
        self.rest = None
        self.segments = (*self.segments, *segments)
        self.trajs.extend([None] * len(segments))
        self._total = sum(s.duration_est for s in self.segments) or 1.0

    def reject_rest(self, reason: str, t: float) -> None:
        """The rest failed its check: none of it runs; the move brakes to rest on its path (a
        brake under way stays as it is) and then faults (``reason``)."""
        self.rest = None
        self.fault_at_stop = reason
        self.cancel(reason, t)

    def checkpoint(self) -> tuple[int, Trajectory | None]:
        """What sampling a tick may change: (segment index, the next segment's trajectory)."""
        i = self.index
        return i, self.trajs[i + 1] if i + 1 < len(self.segments) else None

    def restore(self, checkpoint: tuple[int, Trajectory | None]) -> None:
        """Put back a segment change sampled for a tick that did not go out."""
        index, next_traj = checkpoint
        if self.index != index:
            self.index = index
            if index + 1 < len(self.segments):
                self.trajs[index + 1] = next_traj

    def pause(self, t: float) -> None:
        self.paused = True
        traj = self.trajs[self.index]
        if traj is not None:
            traj.pause(t)

    def resume(self, t: float) -> None:
        self.paused = False
        traj = self.trajs[self.index]
        if traj is not None and not self.segments[self.index].finish_on_stop:
            traj.resume(t)

    def cancel(self, reason: str, t: float) -> None:
        self.cancel_reason = reason
        self.cancelling = True
        traj = self.trajs[self.index]
        if traj is not None and not traj.paused:
            traj.pause(t)
        self.paused = True

    def brake(self, t: float, decel_factor: float) -> Trajectory | None:
        """Brake the running segment to a stop on its path from ``t`` (at its acceleration bound ×
        ``decel_factor``); returns its trajectory, None when it has not started."""
        traj = self.trajs[self.index]
        if traj is not None:
            traj.pause(t, decel_factor=decel_factor)
        return traj


class Streamer:
    """The one part with bus I/O: the lifecycle, the streaming loop and its tick, the status and
    the active move, the commanded and measured state (see the module docstring).

    ``period_s``: clock seconds per tick while a move streams (``rate_hz`` of wall time);
    ``idle_period_s``: between moves; ``configuration_tolerance_rad``: how far the present motor
    angles may be from a configuration at activation."""

    def __init__(
        self,
        bus: ServoBus,
        clock: Clock,
        maps: ArmMaps,
        judge: TrackingJudge,
        faults: FaultMonitor,
        *,
        rate_hz: float,
        period_s: float,
        idle_period_s: float,
        configuration_tolerance_rad: float,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.maps = maps
        self.judge = judge
        self.faults = faults
        self.ids = maps.ids
        self.rate_hz = float(rate_hz)
        self._scale = float(getattr(clock, "scale", 1.0))  # clock seconds per wall second
        self.period_s = float(period_s)
        self.idle_period_s = float(idle_period_s)
        self.configuration_tolerance_rad = float(configuration_tolerance_rad)
        self.batch_wall_s = 0.1
        """Ticks per bus job while a move streams, in wall seconds (10 ticks at 100 Hz): the bus thread
        paces the cycles of a batch itself, so the event loop wakes once per batch, not twice per
        tick. A new move, a pause, a preemption stops a batch before its next cycle; readings that
        show a fault end it after their cycle. 100 ms rather than 50: the supervisor's whole CPU
        about a fifth less (docs/pi_budget.md); the state's measured part is then up to 0.1 s old
        when a record is taken, and says when it was read (``readings_time``)."""
        self.idle_batch_wall_s = 0.12
        """The same between moves (3 ticks at 25 Hz)."""
        self.max_step_periods = 2.0
        """One tick never advances the trajectory time by more than this many periods."""
        # lifecycle
        self._configured = False
        self._active = False
        self._runner: asyncio.Task[None] | None = None  # the streaming task
        self._stop = False
        # the status and the active move
        self._motion = MoveStatus.disabled  # what the stream does; the status shows a fault over it
        self._move: ActiveMove | None = None
        self._move_progress: float | None = None
        # the commanded state (what went out) and the measured state (what was read)
        self._cmd: np.ndarray | None = None
        self._cmd_motors: np.ndarray | None = None
        self._goals: np.ndarray | None = None
        self._prev_goals: np.ndarray | None = None  # the bus goals written before ``_goals``
        self._meas_motors: np.ndarray | None = None
        self._readings: dict[int, ServoReading] = {}
        self._readings_t: float | None = None  # clock time at which those were read
        self._online: dict[int, bool] = {i: False for i in self.ids}
        self._tracking_max: float | None = None  # the largest |goal − measured| of the last read (rad)
        # the trajectory time base and the write times
        self._last_now: float | None = None
        self._move_t = 0.0
        self._last_written: float | None = None
        self._last_reply_m: float | None = None  # when the last reply of a batch came in (monotonic)
        self.last_goal_time: float | None = None
        """Clock time at which the last goals went out on the bus (when the bus and clock tell)."""
        self.last_tick_time: float | None = None
        self.overruns = 0
        # batches
        self._stop_batch = threading.Event()  # set: the batch under way ends before its next cycle
        self._batch: asyncio.Future[Any] | None = None  # the bus job of the batch under way
        self._preempt_pending = False  # the next batch starts now (see _interrupt)
        self._boundary_waiters: list[asyncio.Future[None]] = []  # wait for the batch under way to end
        self._free: asyncio.Event | None = None  # set: no batch until it is (_hold_stream)
        # ticks: listeners and waiters
        self._listeners: list[Callable[[TickRecord], None]] = []
        self._tick_index = 0
        self._tick_waiters: list[tuple[int, asyncio.Future[None]]] = []

    # ------------------------------------------------------------------ lifecycle

    async def configure(self) -> None:
        await self.bus.open()
        await self.bus.configure()
        self._configured = True

    async def activate(self) -> None:
        """Torque on, adopt the present state as the commanded state, start streaming."""
        if not self._configured:
            await self.configure()
        if self._active:
            return
        readings = await self.bus.read_states()
        problem = reading_fault(self.maps, readings, torque_expected=self._active)
        if problem is not None:
            raise ManipulatorFault(problem[1])
        meas = self.maps.motors_of(readings)
        cmd = self.maps.motors_to_config(meas)
        self._cmd = cmd
        self._cmd_motors = self.maps.config_to_motors(cmd)
        self.judge.restart()
        self._goals = self.maps.to_bus(self._cmd_motors)
        self._prev_goals = self._goals
        # five motors, four configuration variables: the present angles must be (close to) a
        # configuration, or the first goal would pull the tendons — the zero offsets are wrong
        mismatch = np.abs(self._cmd_motors - meas)
        worst = int(np.argmax(mismatch))
        if mismatch[worst] > self.configuration_tolerance_rad:
            raise ManipulatorFault(
                f"the present motor angles are not a configuration of the arm: servo {SERVO_ROLES[worst]} "
                f"(id {self.ids[worst]}) is {math.degrees(mismatch[worst]):.1f}° off the actuator map of the "
                "configuration read back (check the zero offsets, re-zero the tendons)"
            )
        # write the adopted goal before torque goes on, so the servos do not jump to a stale goal
        await self.bus.write_goals(dict(zip(self.ids, self._goals.tolist(), strict=True)))
        await self.bus.set_torque(True)
        self._meas_motors = meas
        self._readings = readings
        self._readings_t = self.clock.now()
        self._online = {i: i in readings for i in self.ids}  # the state shows them online from now on
        self.faults.clear()
        self._motion = MoveStatus.idle
        self._active = True
        self._stop = False
        self._runner = asyncio.create_task(self._run(), name="manipulator-stream")

    async def deactivate(self, torque_off: bool = True) -> None:
        """Stop streaming (a running move is cancelled) and, by default, turn torque off."""
        if self._move is not None:
            self._end_move(self._move, MoveCancelled("controller deactivated"))
        self._stop = True
        self._stop_batch.set()  # the bus thread stops streaming the batch under way
        if self._runner is not None:
            self._runner.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._runner
            self._runner = None
        if self._active and torque_off:
            with contextlib.suppress(BusError):
                await self.bus.set_torque(False)
        self._active = False
        self._motion = MoveStatus.disabled
        for _, fut in self._tick_waiters:
            if not fut.done():
                fut.set_exception(ManipulatorBusy("controller deactivated"))
        self._tick_waiters.clear()
        for boundary in self._boundary_waiters:
            if not boundary.done():
                boundary.set_result(None)
        self._boundary_waiters.clear()

    async def close(self) -> None:
        if self._active:
            await self.deactivate()
        await self.bus.close()
        self._configured = False

    # ------------------------------------------------------------------ status, the active move, faults

    @property
    def active(self) -> bool:
        return self._active

    @property
    def status(self) -> MoveStatus:
        """``fault`` while the fault monitor has one (and the controller is active), else what the
        stream does: ``disabled``, ``idle``, ``moving`` or ``paused``."""
        motion = self._motion
        if motion is not MoveStatus.disabled and self.faults.active:
            return MoveStatus.fault
        return motion

    @property
    def move_name(self) -> str | None:
        """The active move's name (None between moves)."""
        return self._move.name if self._move is not None else None

    @property
    def move_progress(self) -> float | None:
        """The active move's progress 0..1 (None between moves)."""
        return self._move_progress if self._move is not None else None

    @property
    def move_future(self) -> asyncio.Future[ArmConfig] | None:
        """What the active move's caller awaits (None between moves)."""
        return self._move.future if self._move is not None else None

    @property
    def running_segment(self) -> Segment | None:
        """The active move's segment under way (None between moves)."""
        return self._move.segment if self._move is not None else None

    @property
    def segment_end_s(self) -> float | None:
        """When the running segment's trajectory ends, in trajectory time (None between moves,
        or before the segment has started)."""
        traj = self._move.trajectory if self._move is not None else None
        return traj.t_end if traj is not None else None

    @property
    def commanded_q(self) -> np.ndarray | None:
        """The commanded configuration (None before activation); not to be changed."""
        return self._cmd

    @property
    def commanded_motors(self) -> np.ndarray | None:
        """The commanded motor angles (axis frame)."""
        return self._cmd_motors

    @property
    def goals(self) -> np.ndarray | None:
        """The bus goals (rad) of the last tick that went out."""
        return self._goals

    @property
    def measured_motors(self) -> np.ndarray | None:
        """The motor angles (axis frame) of the last good reading."""
        return self._meas_motors

    @property
    def readings(self) -> dict[int, ServoReading]:
        """The last reading of each servo (by id); not to be changed."""
        return self._readings

    @property
    def readings_time(self) -> float | None:
        """Clock time at which :attr:`readings` were read (the state read's request, when the
        servos sampled them), or None before the first."""
        return self._readings_t

    def online(self, sid: int) -> bool:
        """Whether servo ``sid`` answered the last read."""
        return self._online.get(sid, False)

    @property
    def tracking_error(self) -> float | None:
        """The largest tracking error of the last good reading (rad)."""
        return self._tracking_max

    @property
    def tick_count(self) -> int:
        return self._tick_index

    def current(self) -> np.ndarray:
        """The commanded configuration (a copy), ManipulatorBusy when inactive."""
        if self._cmd is None:
            raise ManipulatorBusy("the controller is not active")
        return self._cmd.copy()

    def check_start(self, name: str) -> None:
        """Why a move named ``name`` cannot start now (raised), if anything does stop it."""
        if not self._active:
            raise ManipulatorBusy(f"cannot start '{name}': the controller is not active")
        if self.status == MoveStatus.fault:
            raise ManipulatorFault(f"cannot start '{name}': {self.faults.reason}")
        if self._move is not None:
            raise ManipulatorBusy(f"cannot start '{name}': move '{self._move.name}' is running")

    def start(
        self,
        plan: MovePlan,
        on_complete: Callable[[], None] | None = None,
        on_abort: Callable[[], None] | None = None,
    ) -> asyncio.Future[ArmConfig]:
        """Run ``plan`` from the next tick (:meth:`check_start` must pass); returns its awaitable
        (the final commanded configuration, or the exception that ended the move).
        ``on_complete`` is called when it completes, ``on_abort`` when it ends any other way (a
        fault, a cancel, a preemption), in the tick or the call that ends it — before anything
        else runs on the loop (a failsafe decided on that tick sees what it left)."""
        self.check_start(plan.name)
        loop = asyncio.get_running_loop()
        return self._begin(ActiveMove(plan, loop.create_future(), on_complete, on_abort=on_abort))

    def preempt(
        self,
        plan: MovePlan,
        on_complete: Callable[[], None] | None,
        first: Trajectory | None,
        reason: str,
        rest: Callable[[], Sequence[Segment]] | None = None,
    ) -> asyncio.Future[ArmConfig]:
        """End the active move (if any) with MoveCancelled(``reason``) and run ``plan`` from the
        next tick, its first segment on ``first`` when given (the running one, braking).

        ``rest``: the move's further segments, planned and checked only once its first goal is on
        the bus (called then, on the event loop: the emergency retract's brake on the path
        already checked goes out at once, the way back is planned while it brakes). Until they
        come the move holds where ``plan`` ends. If ``rest`` raises, nothing of it is sent: the
        move brakes to its end on ``plan``'s path and then faults (kind ``limit``)."""
        move = ActiveMove(plan, asyncio.get_running_loop().create_future(), on_complete, first, rest)
        if self._move is not None:
            self._end_move(self._move, MoveCancelled(reason))
        return self._begin(move)

    def brake(self, t: float, decel_factor: float) -> Trajectory | None:
        """Brake the active move on its path from trajectory time ``t``
        (:meth:`ActiveMove.brake`); None when nothing has started moving."""
        return self._move.brake(t, decel_factor) if self._move is not None else None

    def _plan_rest(self, move: ActiveMove) -> None:
        """Plan the rest of ``move`` (see :meth:`preempt`), once its first goal has gone out."""
        rest = move.rest
        if rest is None or move is not self._move or move.cancelling:
            return
        try:
            segments = rest()
        except Exception as e:  # (a LimitError: the way back leaves the limits)
            if not isinstance(e, LimitError):
                log.exception("move %s: planning its rest failed", move.name)
            move.reject_rest(
                f"move '{move.name}' stopped where it came to rest, its rest was rejected: {e}", self.move_time()
            )
            self._interrupt()
            return
        held = move.holding
        move.extend(segments)
        if held:  # the batch under way holds: the rest from now, not at its end
            self._interrupt()

    def _rest_after_first_goal(
        self, stop_after: Callable[[int, dict[int, ServoReading]], bool]
    ) -> Callable[[int, dict[int, ServoReading]], bool]:
        """``stop_after`` for a batch of a move whose rest is to be planned: the rest is planned
        on the loop as soon as the batch's first cycle is done (its goals on the bus: the bus
        thread asks ``stop_after`` about its readings), not before (the planning would hold the
        GIL against the bus thread's first write)."""
        move, loop = self._move, asyncio.get_running_loop()
        assert move is not None

        def after(k: int, readings: dict[int, ServoReading]) -> bool:
            if k == 0:
                with contextlib.suppress(RuntimeError):  # (the loop closed: nothing to plan for)
                    loop.call_soon_threadsafe(self._plan_rest, move)
            return stop_after(k, readings)

        return after

    @property
    def batch_running(self) -> bool:
        return self._batch is not None and not self._batch.done()

    async def end_batch(self) -> None:
        """Stop the batch under way before its next cycle and wait until it has ended (its ticks
        finished): what went out is then the commanded state."""
        self._stop_batch.set()
        boundary: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._boundary_waiters.append(boundary)
        await boundary

    def _begin(self, move: ActiveMove) -> asyncio.Future[ArmConfig]:
        self._move = move
        self._interrupt()
        self._move_progress = 0.0
        self._motion = MoveStatus.moving
        return move.future

    def _end_move(self, move: ActiveMove, exc: BaseException | None) -> None:
        if self._move is move:
            self._move = None
            self._move_progress = None
        if self._motion in (MoveStatus.moving, MoveStatus.paused):
            self._motion = MoveStatus.idle
        if exc is None and move.on_complete is not None:
            move.on_complete()
        elif exc is not None and move.on_abort is not None:
            move.on_abort()
        if not move.future.done():
            if exc is None:
                assert self._cmd is not None
                move.future.set_result(arm_config(self._cmd))
            else:
                move.future.set_exception(exc)

    def servo_problem(self) -> str | None:
        """What in the last readings stands in the way of leaving a fault (None: nothing)."""
        return servo_problem(self.maps, self._readings, self._online, torque_expected=self._active)

    def adopt_measured(self) -> None:
        """The commanded state becomes the measured one (after a tracking fault: the arm is where
        it was read, not where it was told to be)."""
        if self._meas_motors is None:
            return
        held = self._cmd_motors
        self._cmd = self.maps.motors_to_config(self._meas_motors)
        self._cmd_motors = self.maps.config_to_motors(self._cmd)
        # the held goals were never reached: not a reference; but the servos head for them until
        # the next goals go out
        heading = None if held is None or self._readings_t is None else (self._readings_t, self._meas_motors, held)
        self.judge.restart(heading)
        self._goals = self.maps.to_bus(self._cmd_motors)
        self._tracking_max = None

    def clear_fault(self) -> None:
        """Leave the fault state (after the cause is gone): the last safe goal stays commanded.
        Refused while the last read still shows a hardware error or a missing servo."""
        if self.status != MoveStatus.fault:
            return
        problem = self.servo_problem()
        if problem is not None:
            raise ManipulatorFault(f"cannot clear the fault: {problem}")
        self.faults.clear()
        self._motion = MoveStatus.idle

    async def reboot_faulted(self, meanwhile: Callable[[], None] | None = None) -> list[int]:
        """Reboot every servo whose last reading shows a hardware error or its alert bit (the bus
        restores its multi-turn position), turn its torque back on and read every servo once
        more: the readings the fault's clearing judges (:meth:`servo_problem`). Returns their ids.

        The stream holds meanwhile (:meth:`_hold_stream`): the batch under way ends before its
        next cycle instead of running to its end (up to ``idle_batch_wall_s``), no batch starts
        until the fresh read is in, and the next one starts at once after it — the failsafe's
        retract after an overload waits for the reboot, not for the stream's ticks (which went on
        writing the held goals to a servo that takes none until it is rebooted).

        ``meanwhile``: called on the loop once the first reboot is on its way (its bus job runs on
        the bus's thread, mostly waiting for the servo): work that would otherwise wait for it."""
        faulted = [i for i in self.ids if (r := self._readings.get(i)) is not None and (r.hardware_error or r.alert)]
        if not faulted:
            return []
        async with self._hold_stream():
            first = asyncio.ensure_future(self.bus.reboot(faulted[0], restore_multiturn=True))
            if meanwhile is not None:
                await asyncio.sleep(0)  # (the reboot's job is handed to the bus's thread)
                meanwhile()
            await first
            for i in faulted[1:]:
                await self.bus.reboot(i, restore_multiturn=True)
            await self.bus.set_torque(True, faulted)
            self._take_readings(await self.bus.read_states(), self.clock.now())
        return faulted

    @contextlib.asynccontextmanager
    async def _hold_stream(self) -> Any:
        """No batch runs inside: the one under way is ended first (before its next cycle), the
        loop plans none until the block is left, then the next one at once."""
        free = self._free = asyncio.Event()
        try:
            if self.batch_running:
                await self.end_batch()
            yield
        finally:
            self._free = None
            free.set()  # (the loop plans its next batch from now)

    def _take_readings(self, readings: dict[int, ServoReading], fallback_t: float) -> tuple[str, str] | None:
        """A read's servos (a tick's, or :meth:`reboot_faulted`'s own): the last readings, when
        they were read (``fallback_t`` when the clock cannot tell), who is online and, when they
        show no fault, the measured motor angles. Returns the fault they show (kind, reason), if any."""
        self._readings = readings
        self._readings_t = self._reading_clock_time(readings, fallback_t)
        for i in self.ids:
            self._online[i] = i in readings
        problem = reading_fault(self.maps, readings, torque_expected=self._active)
        if problem is None:
            self._meas_motors = self.maps.motors_of(readings)
        return problem

    # ------------------------------------------------------------------ pause / resume / cancel

    def pause(self) -> bool:
        """Brake the current move to a stop and hold it there. False when nothing is moving (or
        the move is the emergency retract, which does not pause)."""
        move = self._move
        if move is None or move.paused or move.name == "emergency_retract":
            return False  # the failsafe is not paused (cancel() stops it)
        move.pause(self.move_time())
        self._interrupt()  # the batch under way was sampled unpaused
        return True

    def resume(self) -> bool:
        """Continue a paused move. False when nothing is paused."""
        move = self._move
        if move is None or not move.paused or move.cancelling:
            return False
        move.resume(self.move_time())
        if self._motion == MoveStatus.paused:
            self._motion = MoveStatus.moving
        self._interrupt()
        return True

    def cancel(self, reason: str = "cancelled") -> bool:
        """Brake to a stop and end the move with MoveCancelled. False when nothing is moving."""
        move = self._move
        if move is None:
            return False
        move.cancel(reason, self.move_time())
        self._interrupt()
        return True

    # ------------------------------------------------------------------ listeners, tick waiters

    def add_listener(self, callback: Callable[[TickRecord], None]) -> Callable[[], None]:
        """Call ``callback(tick)`` after every tick (in the streaming task: keep it short).
        Returns a function that removes the listener."""
        self._listeners.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(callback)

        return remove

    async def wait_ticks(self, n: int = 1) -> None:
        """Wait until ``n`` more ticks have run."""
        if not self._active:
            raise ManipulatorBusy("controller is not active")
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._tick_waiters.append((self._tick_index + n, fut))
        await fut

    # ------------------------------------------------------------------ streaming

    async def _run(self) -> None:
        next_t = self.clock.now()
        while not self._stop:
            if self._free is not None:  # the bus is another's for a moment (_hold_stream)
                await self._free.wait()
                next_t = self.clock.now()
                continue
            stopped_early = False
            try:
                stopped_early = await self.update(next_t)
            except Exception as e:  # never let the streaming task die silently
                log.exception("manipulator tick failed")
                self.faults.enter("internal", f"controller tick failed: {type(e).__name__}: {e}")
                if self._move is not None:
                    self._end_move(self._move, ManipulatorFault(self.faults.reason or "internal error"))
                await asyncio.sleep(self.idle_period_s / self._scale)  # a batch that fails at once must not spin
            if self._boundary_waiters:  # an emergency retract waits to plan from the ticks that went out
                for fut in self._boundary_waiters:
                    if not fut.done():
                        fut.set_result(None)
                self._boundary_waiters.clear()
                await asyncio.sleep(0)
            now = self.clock.now()
            if stopped_early or self._preempt_pending:
                self._preempt_pending = False
                next_t = now  # a move started, was preempted, paused...: its next goal now
                continue
            last = self.last_tick_time if self.last_tick_time is not None else now
            next_t = last + (self.period_s if self._move is not None else self.idle_period_s)
            next_t = max(next_t, now)

    def _interrupt(self) -> None:
        """Something changed what the next goals must be (a move started or was preempted, a
        pause, resume or cancel): the batch under way stops before its next cycle, and the next
        one is planned at once."""
        self._preempt_pending = True
        self._stop_batch.set()

    def _segment_end_clock(self, last_now: float, move_t: float) -> float | None:
        """When the running segment's trajectory ends, on the clock (None if unknown or past):
        the loop ticks then, so a move ends — and the next segment starts — on time instead of
        up to one period late (under --time-scale 10 a period is 0.1 s of mission)."""
        move = self._move
        traj = move.trajectory if move is not None else None
        if traj is None:
            return None
        end = last_now + (traj.t_end - move_t)  # move time → clock time
        return end if last_now < end else None

    def _step_time_base(self, last_now: float | None, move_t: float, now: float) -> tuple[float, float]:
        """The trajectory time base after a tick at clock time ``now``: clock time, except that
        one tick never advances it by more than ``max_step_periods`` periods (a late tick must
        not make the goal jump). Returns the new (last tick time, move time)."""
        if last_now is None:
            return now, now
        step = now - last_now
        return now, move_t + min(max(step, 0.0), self.max_step_periods * self.period_s)

    def move_time(self) -> float:
        """Time on the trajectory time base at the last tick that went out."""
        return self._move_t if self._last_now is not None else self.clock.now()

    def _batch_move_times(self, t0: float, n_max: int, period: float) -> list[float]:
        """The move times of the ticks :meth:`_plan_batch` will sample from ``t0`` (the same
        steps as its loop, up to the running segment's end), for the path's prefetch."""
        last_now, move_t = self._last_now, self._move_t
        out: list[float] = []
        t = t0
        for k in range(n_max):
            if k:
                t += period
            seg_end = self._segment_end_clock(last_now, move_t) if last_now is not None else None
            if seg_end is not None and t > seg_end:
                t = seg_end
            last_now, move_t = self._step_time_base(last_now, move_t, t)
            out.append(move_t)
            if seg_end is not None and t >= seg_end:
                break
        return out

    def _plan_batch(self, t0: float) -> list[_Tick]:
        """The next ticks from clock time ``t0``: up to ``batch_wall_s`` of wall time of them
        (``idle_batch_wall_s`` between moves), sampled and mapped to goals in one go. A batch
        ends with the tick at its segment's end (the next segment starts from the next batch),
        the move's last tick, or a tick that would leave the limits (which holds, and faults)."""
        assert self._goals is not None and self._cmd_motors is not None and self._cmd is not None
        move = self._move if self.status != MoveStatus.fault else None
        period = self.period_s if self._move is not None else self.idle_period_s
        wall = self.batch_wall_s if self._move is not None else self.idle_batch_wall_s
        n_max = max(1, round(wall * self._scale / period))
        last_now, move_t = self._last_now, self._move_t
        if move is not None:
            traj = move.trajectory
            # (a pause starting now changes the law at its first sample; a trajectory already
            # braking — paused, or the emergency retract's brake — keeps it)
            if traj is not None and not (move.paused and not traj.paused):
                traj.prefetch(self._batch_move_times(t0, n_max, period))
        ticks: list[_Tick] = []
        qs: list[np.ndarray] = []
        t = t0
        for k in range(n_max):
            if k:
                t = ticks[-1].t_clock + period
            seg_end = self._segment_end_clock(last_now, move_t) if move is not None and last_now is not None else None
            if seg_end is not None and t > seg_end:
                t = seg_end
            last_now, move_t = self._step_time_base(last_now, move_t, t)
            tick = _Tick(t_clock=t, t_move=move_t, move=self._move.name if self._move is not None else None)
            ticks.append(tick)
            if move is None:
                continue
            tick.undo = move.checkpoint()
            index = move.index
            try:
                q, tick.done, tick.stopped_for_end, tick.paused_at_rest, tick.progress = move.sample(move_t)
            except Exception as e:  # an IK sample that fails mid-path, a bad configuration...
                log.exception("move %s: sampling failed", move.name)
                tick.violation = f"could not compute the next configuration ({type(e).__name__}: {e})"
                break
            qs.append(q)
            if tick.done or tick.stopped_for_end or move.index != index or (seg_end is not None and t >= seg_end):
                break
        if qs:  # the batch's configurations through the actuator map and the limits in one call
            qa = np.array(qs)
            motors, ok = self.maps.motors_within_limits(qa)
            bus = self.maps.to_bus(motors)
            for k, q in enumerate(qs):
                if not ok[k]:
                    ticks[k].violation = self.maps.first_violation(q[None, :]) or "outside the limits"
                    del ticks[k + 1 :]
                    break
                ticks[k].cmd = (q, motors[k], bus[k])
        return ticks

    async def update(self, t0: float) -> bool:
        """One step of the loop from clock time ``t0``: plan a batch of ticks (sample the active
        move, check and map in one call: no I/O), stream it as one bus job (the bus thread paces
        the cycles: write, read), then finish each tick that went out (judge, faults, end of the
        move, listeners). True when it was stopped before its end (``_interrupt``). The loop calls
        it; a benchmark may wrap it to time a step."""
        ticks = self._plan_batch(t0)
        assert self._goals is not None
        cycles: list[dict[int, float]] = []
        refs: list[np.ndarray] = []  # each cycle's previous goals, for _stop_check
        refs2: list[np.ndarray] = []  # and the goals before those
        prev = self._goals
        prev2 = self._prev_goals if self._prev_goals is not None else prev
        for tk in ticks:
            g = tk.out = tk.cmd[2] if tk.cmd is not None else prev  # a tick without new goals holds the last ones
            cycles.append(dict(zip(self.ids, g.tolist(), strict=True)))
            refs.append(prev)
            refs2.append(prev2)
            prev2, prev = prev, g
        replies: list[float] = []  # when each cycle's reply came in (bus thread, monotonic)
        monotonic_at = getattr(self.clock, "monotonic_at", None)
        now_c, now_m = self.clock.now(), time.monotonic()
        due = [
            float(monotonic_at(tk.t_clock)) if monotonic_at is not None else now_m + (tk.t_clock - now_c) / self._scale
            for tk in ticks
        ]
        self._stop_batch.clear()
        late_s = 0.5 * (self.period_s if self._move is not None else self.idle_period_s) / self._scale
        stop_after = self.judge.stop_check(refs, refs2, replies)
        move = self._move
        resting = move is not None and move.rest is not None and any(tk.cmd is not None for tk in ticks)
        if resting:
            stop_after = self._rest_after_first_goal(stop_after)
        self._batch = self.bus.start_stream(cycles, due, self._stop_batch, stop_after, late_s)
        try:
            results = await self._batch
        finally:
            self._batch = None
        for k, (tk, (written, res)) in enumerate(zip(ticks, results, strict=False)):
            before = self._last_reply_m if k == 0 else (replies[k - 1] if k - 1 < len(replies) else None)
            self._finish_tick(tk, written, res, replies[k] if k < len(replies) else None, before)
        if resting and results and move is not None:
            self._plan_rest(move)  # (the first cycle's readings did not come, but its goals went out)
        if replies:
            self._last_reply_m = replies[-1]
        if len(results) < len(ticks):
            self._undo(ticks[len(results)])
            return self._stop_batch.is_set()
        return False

    def _undo(self, tick: _Tick) -> None:
        """A batch stopped before ``tick``: put back a segment change sampled for it."""
        move = self._move
        if tick.undo is None or move is None:
            return
        move.restore(tick.undo)

    def _finish_tick(
        self,
        tk: _Tick,
        written: float | None,
        res: dict[int, ServoReading] | BusError,
        replied: float | None = None,
        before: float | None = None,
    ) -> None:
        """What a tick does once its cycle ran: adopt its goals, take in the readings (faults,
        tracking), end a move that ended, and tell the listeners. ``replied``: when the reply of
        its read came in, ``before``: when the one before it did (monotonic), if known."""
        self._last_now, self._move_t = tk.t_clock, tk.t_move
        self.last_tick_time = tk.t_clock
        move = self._move
        if tk.violation is not None and move is not None:
            self.faults.enter("limit", f"move '{move.name}' would leave the limits: {tk.violation}")
        self._prev_goals = self._goals
        if tk.cmd is not None:
            self._cmd, self._cmd_motors, self._goals = tk.cmd
            self._move_progress = tk.progress
            if tk.paused_at_rest and self._motion == MoveStatus.moving:
                self._motion = MoveStatus.paused
        assert self._cmd is not None and self._goals is not None and self._cmd_motors is not None
        goals = tk.out if tk.out is not None else self._goals  # (the listeners see what its cycle wrote)
        t_written = tk.t_clock
        readings: dict[int, ServoReading] | None = None
        if isinstance(res, ServoMissing):
            for i in res.ids:
                self._online[i] = False
            self.faults.enter("missing", f"servo(s) {self.maps.names(res.ids)} not answering")
        elif isinstance(res, ServoHardwareError):
            self.faults.enter("hardware", hardware_reason(self.maps, res.id, res.bits))
        elif isinstance(res, BusError):
            self.faults.bus_error(res)
        else:
            readings = res
        fresh_write = written is not None and written != self._last_written  # this tick's goals went out
        if fresh_write:
            self._last_written = written
            at_monotonic = getattr(self.clock, "at_monotonic", None)
            if at_monotonic is not None:
                t_written = self.last_goal_time = float(at_monotonic(written))
            if tk.move is not None and t_written - tk.t_clock > self.period_s:
                self.overruns += 1  # went out more than a period after its time
            self.judge.wrote(t_written, self._cmd_motors, before)
        went_out = readings is not None or fresh_write
        if readings is not None:
            self.faults.bus_ok()
            problem = self._take_readings(readings, tk.t_clock)
            tripped = self.judge.tripped(readings)  # the servos stopped at the trip: follow from what is read
            if problem is None:
                assert self._meas_motors is not None
                abs_err = self.judge.error(readings, self._meas_motors, self._cmd_motors, t_written, replied, tripped)
                worst = int(np.argmax(abs_err))
                err = self._tracking_max = float(abs_err[worst])
                if err > self.judge.limit_rad and self.status != MoveStatus.fault:
                    self.faults.enter(
                        "tracking",
                        f"tracking error of servo {SERVO_ROLES[worst]} (id {self.ids[worst]}) is "
                        f"{math.degrees(err):.1f}° (limit {math.degrees(self.judge.limit_rad):.1f}°)",
                    )
            else:
                self.faults.enter(*problem)
                self.judge.lost()
        if went_out:
            self.judge.went_out(t_written, self._cmd_motors)
        # end of move bookkeeping
        move = self._move
        if move is not None:
            if tk.stopped_for_end and move.fault_at_stop is not None:
                self.faults.enter("limit", move.fault_at_stop)  # at rest where the brake ended
            if self.status == MoveStatus.fault:
                self._end_move(move, ManipulatorFault(self.faults.reason or "fault"))
            elif tk.done:
                self._end_move(move, None)
            elif tk.stopped_for_end:
                self._end_move(move, MoveCancelled(move.cancel_reason))
        self._tick_index += 1
        if self._listeners:  # (the supervisor has none: no record 100 times a second for nobody)
            self._tell_listeners(tk, t_written, goals)
        if self._tick_waiters:
            keep = []
            for target, fut in self._tick_waiters:
                if self._tick_index >= target:
                    if not fut.done():
                        fut.set_result(None)
                else:
                    keep.append((target, fut))
            self._tick_waiters = keep

    def _reading_clock_time(self, readings: dict[int, ServoReading], fallback: float) -> float:
        """The clock time of a cycle's readings (their ``t_s`` is ``time.monotonic()``)."""
        at_monotonic = getattr(self.clock, "at_monotonic", None)
        first = next(iter(readings.values()), None)
        if at_monotonic is None or first is None:
            return fallback
        return float(at_monotonic(first.t_s))

    def _tell_listeners(self, tk: _Tick, t_written: float, goals: np.ndarray) -> None:
        assert self._cmd is not None and self._cmd_motors is not None
        rec = TickRecord(
            index=self._tick_index,
            t_s=t_written,
            tick_t_s=tk.t_clock,
            move_t_s=tk.t_move,
            goals_rad=tuple(goals.tolist()),
            commanded=tuple(self._cmd.tolist()),
            motors_commanded=tuple(self._cmd_motors.tolist()),
            motors_measured=None if self._meas_motors is None else tuple(self._meas_motors.tolist()),
            tracking_error_rad=self._tracking_max,
            status=self.status,
            move=tk.move,
            fault=self.faults.reason,
        )
        for cb in list(self._listeners):
            try:
                cb(rec)
            except Exception:
                log.exception("manipulator tick listener %r failed", cb)
