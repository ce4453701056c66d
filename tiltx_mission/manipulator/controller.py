"""The manipulator controller: moves in configuration space, streamed to the five servos.

Lifecycle (as in ros2_control): ``await configure()`` (open and configure the bus),
``await activate()`` (torque on, read the present state and adopt it as the commanded state,
start streaming), ``await deactivate()`` (stop streaming, torque off), ``await close()``.

**The streaming loop.** While active, one task ticks at ``rate_hz`` of *wall-clock* time: under
``--time-scale X`` (simulators only) each tick covers X/rate_hz seconds of mission time, because
the bus and the emulator cannot carry more transactions per wall second (at 1 Mbaud about 330);
the moves then keep their mission-time duration and run X times faster (the emulated servos
move X times faster too). The tracking limit stays the profile's, but a wall-clock hiccup
costs X times more mission time, so there a servo is also judged against where a healthy servo
could be (``_Follower``), and after a bus watchdog trip (the host held up for longer than the
watchdog) against where it could have stopped. On hardware X = 1 and nothing changes. Between moves the
loop ticks at ``idle_rate_hz`` (25 Hz: it still feeds the bus watchdog and watches the servos).

**Batches.** The ticks go to the bus a batch at a time (``batch_wall_s``, 50 ms: five ticks at
100 Hz; ``idle_batch_wall_s`` between moves): the loop samples the batch's configurations, maps
and checks them in one vectorised call, and hands the batch to the bus as one job
(``ServoBus.start_stream``). The bus's owner thread waits for each tick's time itself and writes
and reads; the event loop wakes once per batch, not twice per tick (here that took the
supervisor from about 11 % of a core to about 7 % while the arm moves). Nothing waits for a
batch to end that must not: a
batch ends early, before its next cycle, when its readings show something to act on (a hardware
error or alert, torque off, a tripped bus watchdog, a servo farther from its goal than the
tracking limit: ``_stop_check``, run on the bus thread), when a cycle fails, when the bus
thread finds a cycle's time gone by more than half a period (after a stall: sending the late
ticks back to back would make the goals run ahead of the servos; the next batch is planned from
then, the move time advancing by at most ``max_step_periods``), and when the
controller is told something new (``_interrupt``: a move starts, ``pause``/``resume``/``cancel``,
``emergency_retract``, which first waits for the batch under way to end so that it brakes from
the goals that really went out). A batch also ends with the tick at its segment's end, so a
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
   goal before it: ``_tracking_reference``);
6. faults: a servo hardware error or alert bit, a missing servo, a bus error that persists for
   ``bus_error_ticks`` ticks in a row, or a tracking error above ``limits.tracking_error_deg``
   stops the move, holds the last safe goal (it keeps being written, which also keeps the servos'
   bus watchdog fed) and records the reason. The move's awaitable raises :class:`ManipulatorFault`.

**Moves** are coroutines that return when the move ends (the final commanded
:class:`~tiltx_mission.messages.ArmConfig`). A move is planned and checked as a whole before it
starts: every configuration it would stream (the path at tick resolution) is checked against the
limits, and a violation raises :class:`~tiltx_mission.errors.LimitError` naming the limit —
nothing is written. Speeds: the profile's axis limits × ``speed_factor`` (≤ 1), and no motor
faster than ``motor_speed_margin`` × its profile velocity. Only one move runs at a time
(:class:`ManipulatorBusy` otherwise), except :meth:`emergency_retract`, which preempts.

``pause()`` brakes to a stop on the path and holds; ``resume()`` continues; ``cancel()`` brakes
and ends the move with :class:`MoveCancelled`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltx_mission.clock import Clock, ScaledClock
from tiltx_mission.errors import HardwareError, LimitError, TiltxError, UserError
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
from tiltx_mission.messages import ArmConfig, ManipulatorState, MoveStatus, ServoState
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile
from tiltx_mission.servo.bus import (
    BusError,
    ServoBus,
    ServoHardwareError,
    ServoMissing,
    ServoReading,
)

log = logging.getLogger(__name__)

TICKS_PER_REV = 4096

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
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV

HARDWARE_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}


def describe_hardware_error(bits: int) -> str:
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & (1 << bit)]
    return ", ".join(names) if names else "unknown"


class ManipulatorFault(HardwareError):
    """The controller stopped a move because of a fault; ``reason`` says which."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class MoveCancelled(TiltxError):
    """The move was cancelled (by ``cancel()`` or preempted by ``emergency_retract()``)."""


class ManipulatorBusy(UserError):
    """A move was requested while another one runs (or the controller is not active)."""


class MoveLockedOut(TiltxError):
    """A move was requested after :meth:`ManipulatorController.lockout` (a failsafe): only the
    emergency retract may move the arm."""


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
class _Segment:
    path: Path
    limits: AxisLimits
    finish_on_stop: bool = False  # a braking segment ends when it comes to rest
    traj: Trajectory | None = None
    duration_est: float = 0.0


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


@dataclass
class _Tick:
    """One planned tick of a batch (see ``ManipulatorController._plan_batch``)."""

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


class _Follower:
    """Where healthy servos can be, under ``--time-scale X`` (the tracking reference there).

    An ideal servo heads for its goal at its speed cap from the moment the goal is written (the
    emulator's servo with Profile Acceleration 0 does exactly that). The servos' own time is not
    the host's: a goal takes effect when the emulator's thread takes the packet in, some time
    between the host's write and the reply to the read after it, and the state is sampled
    between the read's request and its reply. So a healthy servo's motor angle, at the read of
    tick k, is this follower's at some time of the window [request − lag, reply], lag the
    longest write → reply of the goals since (a uniform lag shifts the whole follower in
    time). The host's own records are late too: a write's time is taken after the write call,
    and the emulator's thread may have taken the packet in before it (the GIL), so a goal may
    have taken effect as early as the moment the previous reply was in hand ("lead"): the window
    runs to reply + lead. Each motor's follower is monotone between two writes, so its range
    over the window is spanned by the window's ends and the writes inside it. Times are clock
    (mission) seconds.
    """

    def __init__(self, vmax_rad_s: np.ndarray, keep: int = 8) -> None:
        self.vmax = vmax_rad_s
        self._writes: collections.deque[list[Any]] = collections.deque(maxlen=keep)
        """[t written, angles then, goal, write → reply lag, previous reply → write lead] per
        write, oldest first."""

    def reset(self, t: float, motors: np.ndarray, goal: np.ndarray | None = None) -> None:
        """The servos are at ``motors`` at ``t``, heading for ``goal`` (default: nowhere)."""
        self._writes.clear()
        self._writes.append([t, motors.copy(), (motors if goal is None else goal).copy(), 0.0, 0.0])

    @property
    def ready(self) -> bool:
        return bool(self._writes)

    def at(self, t: float) -> np.ndarray:
        w = self._writes
        k = len(w) - 1
        while k > 0 and w[k][0] > t:
            k -= 1
        t_w, pos, goal = w[k][0], w[k][1], w[k][2]
        reach = self.vmax * max(0.0, t - t_w)
        return np.asarray(pos + np.clip(goal - pos, -reach, reach))

    def write(self, t: float, goal: np.ndarray, lead: float = 0.0) -> None:
        if self._writes and t < self._writes[-1][0]:
            t = self._writes[-1][0]
        self._writes.append([t, self.at(t), goal.copy(), 0.0, max(0.0, lead)])

    def replied(self, t_reply: float) -> None:
        """The reply of the read after the newest write came in at ``t_reply``."""
        if self._writes:
            last = self._writes[-1]
            last[3] = max(last[3], t_reply - last[0])

    def distance(self, measured: np.ndarray, t_request: float, t_reply: float) -> np.ndarray:
        """Per motor: how far ``measured`` is outside every angle a healthy servo could have had
        when it was sampled, between ``t_request`` and ``t_reply`` (0 inside)."""
        recent = list(self._writes)[-3:]
        lag, lead = max(w[3] for w in recent), max(w[4] for w in recent)
        t0, t1 = t_request - lag, max(t_reply, t_request) + lead
        pts = [self.at(t0), self.at(t1)] + [w[1] for w in self._writes if t0 < w[0] < t1]
        arr = np.array(pts)
        lo, hi = arr.min(axis=0), arr.max(axis=0)
        return np.asarray(np.maximum(lo - measured, 0.0) + np.maximum(measured - hi, 0.0))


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


def _cfg(c: ArmConfig | Sequence[float] | np.ndarray) -> np.ndarray:
    if isinstance(c, ArmConfig):
        return np.array([c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad], dtype=float)
    if hasattr(c, "tilt_rad"):  # any object with the four fields (e.g. a kinematics config)
        return np.array([c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad], dtype=float)  # type: ignore[union-attr]
    a = np.asarray(c, dtype=float)
    if a.shape != (4,):
        raise ValueError("a configuration is (tilt_rad, extension_m, kappa_per_m, phi_rad)")
    return a.copy()


def _arm_config(q: np.ndarray) -> ArmConfig:
    return ArmConfig(
        tilt_rad=float(q[TILT]), extension_m=float(q[EXT]), kappa_per_m=float(q[KAPPA]), phi_rad=float(q[PHI])
    )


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
    ) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        self.bus = bus
        self.model = model
        self.profile = profile
        self.clock: Clock = clock if clock is not None else ScaledClock(1.0)
        self.rate_hz = float(rate_hz)
        self._scale = scale = float(getattr(self.clock, "scale", 1.0))  # clock seconds per wall second
        self.period_s = scale / self.rate_hz
        """Mission-clock seconds per tick (the tick rate itself is ``rate_hz`` of wall time)."""
        idle = self.rate_hz if not idle_rate_hz else min(float(idle_rate_hz), self.rate_hz)
        self.idle_period_s = scale / idle
        """Between moves the loop ticks at ``idle_rate_hz`` (default 25 Hz: it still feeds the servos'
        bus watchdog and watches them); a move wakes it at once and streams at ``rate_hz``."""
        self.batch_wall_s = 0.05
        """Ticks per bus job while a move streams, in wall seconds (5 ticks at 100 Hz): the bus thread
        paces the cycles of a batch itself, so the event loop wakes once per batch, not twice per
        tick. A new move, a pause, a preemption stops a batch before its next cycle."""
        self.idle_batch_wall_s = 0.12
        """The same between moves (3 ticks at 25 Hz)."""
        self._stop_batch = threading.Event()  # set: the batch under way ends before its next cycle
        self._batch: asyncio.Future[Any] | None = None  # the bus job of the batch under way
        self._preempt_pending = False  # the next batch starts now (see _interrupt)
        self._boundary_waiters: list[asyncio.Future[None]] = []  # wait for the batch under way to end
        self._state_cache: tuple[tuple[Any, ...], ManipulatorState] | None = None
        self._meas_cache: (
            tuple[bytes, ArmConfig, tuple[float, float, float], tuple[float, float, float, float]] | None
        ) = None
        self.bus_error_ticks = int(bus_error_ticks)
        self.motor_speed_margin = float(motor_speed_margin)
        self.ik_tolerance_m = float(ik_tolerance_m)
        self.stow_tolerance = stow_tolerance

        servos = profile.servos
        self.ids: tuple[int, ...] = servos.ids
        self._direction = np.array([servos.axis(r).direction for r in SERVO_ROLES], dtype=float)
        self._offset = np.array([servos.axis(r).zero_offset_ticks for r in SERVO_ROLES], dtype=float) * RAD_PER_TICK
        # motor speed caps (rad/s) from the profile velocity written to each servo
        self._motor_vmax = np.array(
            [servos.axis(r).profile_velocity_rev_min * 2 * math.pi / 60.0 for r in SERVO_ROLES], dtype=float
        )
        # profile acceleration 0 means "unlimited" on a Dynamixel
        self._motor_amax = np.array(
            [
                (a.profile_acceleration_rev_min2 / 3600.0 * 2 * math.pi)
                if a.profile_acceleration_rev_min2 > 0
                else math.inf
                for a in (servos.axis(r) for r in SERVO_ROLES)
            ],
            dtype=float,
        )
        self.configuration_tolerance_rad = math.radians(profile.limits.tracking_error_deg)
        """How far the present motor angles may be from a configuration at activation."""
        self.tracking_limit_rad = self.configuration_tolerance_rad
        """The profile's tracking limit, as written, at every time scale (see ``_Follower``)."""
        self.scaled_tracking = scale != 1.0
        """Under ``--time-scale X`` (simulators only) a tick is X times longer in mission time, so
        "the previous goal" is X times farther from where the servos may be, and a wall-clock
        hiccup of the simulation (the GIL, a loaded machine) costs X times more mission time:
        there a servo is also judged against where a healthy servo could be (``_Follower``), and
        the smaller of the two errors counts. At X = 1 (hardware) only the previous goal counts."""
        # the follower's speed: each servo's Profile Velocity (0 = its no-load speed, ~103 rev/min)
        vmax_f = np.where(self._motor_vmax > 0, self._motor_vmax, 103.0 * 2 * math.pi / 60.0)
        self._follower = _Follower(vmax_f)
        self._follower_stale = True  # reset to the measured angles at the next good reading
        self._last_read_t: float | None = None  # clock time of the last state read judged by the follower
        # A servo with a Profile Acceleration A re-plans a trapezoid to every new goal, so it follows
        # a goal moving at speed v with a steady lag of v²/2A. Keep that lag within half the tracking
        # limit: v ≤ √(A · limit). (Streaming wants A = 0, "unlimited": the host shapes the motion.)
        lag_cap = np.sqrt(self._motor_amax * self.tracking_limit_rad)
        self.motor_speed_cap_rad_s = np.minimum(self.motor_speed_margin * self._motor_vmax, lag_cap)
        self.motor_accel_cap_rad_s2 = self.motor_speed_margin * self._motor_amax

        self._configured = False
        self._active = False
        self._task: asyncio.Task[None] | None = None
        self._stop = False
        self._status = MoveStatus.disabled
        self._fault: str | None = None
        self._fault_kind: str | None = None
        self._cmd: np.ndarray | None = None
        self._cmd_motors: np.ndarray | None = None
        self._goals: np.ndarray | None = None
        self._prev_goals: np.ndarray | None = None  # the bus goals written before ``_goals``
        self._last_reply_m: float | None = None  # when the last reply of a batch came in (monotonic)
        self._meas_motors: np.ndarray | None = None
        self._readings: dict[int, ServoReading] = {}
        self._online: dict[int, bool] = {i: False for i in self.ids}
        self._tracking_max: float | None = None  # the largest |goal − measured| of the last read (rad)
        self._move: _Move | None = None
        self._lockout: str | None = None  # set once by a failsafe: only emergency_retract moves
        self._move_progress: float | None = None
        self._bus_errors = 0
        self._insertions: list[_Insertion] = []
        self._calibrated = _CalibratedInsertions(profile)  # insertions along the calibrated model
        self._listeners: list[Callable[[TickRecord], None]] = []
        self._tick_index = 0
        self._tick_waiters: list[tuple[int, asyncio.Future[None]]] = []
        self.max_step_periods = 2.0
        self._last_now: float | None = None
        self._move_t = 0.0
        self.last_goal_time: float | None = None
        """Clock time at which the last goals went out on the bus (when the bus and clock tell)."""
        self._last_written: float | None = None
        self._goal_history: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=4)
        """(clock time written, motor goals) of the last ticks, for the tracking reference."""
        self.last_tick_time: float | None = None
        self.overruns = 0
        self.on_fault: Callable[[str, str], None] | None = None
        """Called with (kind, reason) when the controller enters a fault (from its tick: keep it
        short). The supervisor uses it to run its safety rules at once."""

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
        self._check_readings(readings, raise_now=True)
        meas = self._axis_motors(readings)
        cmd = self._motors_to_config(meas)
        self._cmd = cmd
        self._cmd_motors = self._config_to_motors(cmd)
        self._goal_history.clear()
        self._follower_stale = True
        self._goals = self._to_bus(self._cmd_motors)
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
        self._online = {i: i in readings for i in self.ids}  # the state shows them online from now on
        self._fault = None
        self._fault_kind = None
        self._status = MoveStatus.idle
        self._active = True
        self._stop = False
        self._task = asyncio.create_task(self._run(), name="manipulator-stream")

    async def deactivate(self, torque_off: bool = True) -> None:
        """Stop streaming (a running move is cancelled) and, by default, turn torque off."""
        if self._move is not None:
            self._end_move(self._move, MoveCancelled("controller deactivated"))
        self._stop = True
        self._stop_batch.set()  # the bus thread stops streaming the batch under way
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._active and torque_off:
            with contextlib.suppress(BusError):
                await self.bus.set_torque(False)
        self._active = False
        self._status = MoveStatus.disabled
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

    async def __aenter__(self) -> ManipulatorController:
        await self.activate()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ maps

    def _to_bus(self, motors: np.ndarray) -> np.ndarray:
        return self._direction * motors + self._offset

    def _from_bus(self, bus_rad: np.ndarray) -> np.ndarray:
        return self._direction * (bus_rad - self._offset)

    def _axis_motors(self, readings: dict[int, ServoReading]) -> np.ndarray:
        return self._from_bus(np.array([readings[i].position_rad for i in self.ids], dtype=float))

    def _config_to_motors(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.config_to_motors(q[TILT], q[EXT], q[KAPPA], q[PHI]), dtype=float)

    def _motors_to_config(self, motors: np.ndarray) -> np.ndarray:
        return _cfg(self.model.motors_to_config(motors))

    # ------------------------------------------------------------------ state

    @property
    def active(self) -> bool:
        return self._active

    @property
    def status(self) -> MoveStatus:
        return self._status

    @property
    def fault(self) -> str | None:
        return self._fault

    @property
    def commanded(self) -> ArmConfig | None:
        return None if self._cmd is None else _arm_config(self._cmd)

    @property
    def measured(self) -> ArmConfig | None:
        if self._meas_motors is None:
            return None
        return _arm_config(self._motors_to_config(self._meas_motors))

    @property
    def tick_count(self) -> int:
        return self._tick_index

    @property
    def insertions(self) -> int:
        """How many insertions :meth:`retract` would back out of (0: none)."""
        return len(self._insertions)

    @property
    def fault_kind(self) -> str | None:
        """missing, hardware, torque, bus, tracking, limit or internal (None without a fault)."""
        return self._fault_kind

    @property
    def is_stowed(self) -> bool:
        """At rest at ``model.stowed`` (commanded within ``stow_tolerance`` of tilt, extension,
        curvature; the measured motors within the tracking limit of the commanded ones)."""
        if self._cmd is None or self._move is not None or self._status not in (MoveStatus.idle, MoveStatus.holding):
            return False
        st = _cfg(self.model.stowed)
        d = np.abs(self._cmd - st)
        tol = self.stow_tolerance
        if d[TILT] > tol[0] or d[EXT] > tol[1] or d[KAPPA] > tol[2]:
            return False
        return not (self._tracking_max is None or self._tracking_max > self.tracking_limit_rad)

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

    def state(self) -> ManipulatorState:
        """A snapshot for the supervisor and the dashboard (built once per tick and state change:
        the safety monitor, the log and the link all ask for it)."""
        key = (self._tick_index, self._status, id(self._move), self._fault, self._move_progress)
        if self._state_cache is not None and self._state_cache[0] == key:
            return self._state_cache[1]
        st = self._build_state()
        self._state_cache = (key, st)
        return st

    def _build_state(self) -> ManipulatorState:
        t = self.clock.now()
        meas_cfg = None
        tip_p = None
        tip_q = None
        if self._meas_motors is not None:
            # the arm at rest reads the same angles tick after tick: its kinematics once
            key = self._meas_motors.tobytes()
            if self._meas_cache is None or self._meas_cache[0] != key:
                mq = self._motors_to_config(self._meas_motors)
                T = np.asarray(self.model.fk(mq[TILT], mq[EXT], mq[KAPPA], mq[PHI]), dtype=float)
                tip = (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
                self._meas_cache = (key, _arm_config(mq), tip, _quat_from_matrix(T[:3, :3]))
            _, meas_cfg, tip_p, tip_q = self._meas_cache
        # Validated constructors: pydantic-core validates these small models faster than
        # ``model_construct`` builds them (its Python loop over the fields), and checks them too.
        servos = []
        for k, (role, sid) in enumerate(zip(SERVO_ROLES, self.ids, strict=True)):
            r = self._readings.get(sid)
            goal = None if self._goals is None else float(self._goals[k])
            if r is None or not self._online.get(sid, False):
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
                        else (self._active and not r.hardware_error),
                        goal_position_rad=goal,
                    )
                )
        return ManipulatorState(
            t_s=t,
            status=self._status,
            move=self._move.name if self._move is not None else None,
            move_progress=self._move_progress if self._move is not None else None,
            commanded=self.commanded,
            measured=meas_cfg,
            tip_position_u_m=tip_p,
            tip_q_u=tip_q,
            tracking_error_rad=self._tracking_max,
            fault=self._fault,
            fault_kind=self._fault_kind,
            servos=servos,
            stowed=self.is_stowed,
        )

    # ------------------------------------------------------------------ streaming

    async def _run(self) -> None:
        next_t = self.clock.now()
        while not self._stop:
            stopped_early = False
            try:
                stopped_early = await self._stream_batch(next_t)
            except Exception as e:  # never let the streaming task die silently
                log.exception("manipulator tick failed")
                self._set_fault("internal", f"controller tick failed: {type(e).__name__}: {e}")
                if self._move is not None:
                    self._end_move(self._move, ManipulatorFault(self._fault or "internal error"))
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
        traj = move.current.traj if move is not None else None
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

    def _plan_batch(self, t0: float) -> list[_Tick]:
        """The next ticks from clock time ``t0``: up to ``batch_wall_s`` of wall time of them
        (``idle_batch_wall_s`` between moves), sampled and mapped to goals in one go. A batch
        ends with the tick at its segment's end (the next segment starts from the next batch),
        the move's last tick, or a tick that would leave the limits (which holds, and faults)."""
        assert self._goals is not None and self._cmd_motors is not None and self._cmd is not None
        move = self._move if self._status != MoveStatus.fault else None
        period = self.period_s if self._move is not None else self.idle_period_s
        wall = self.batch_wall_s if self._move is not None else self.idle_batch_wall_s
        n_max = max(1, round(wall * self._scale / period))
        last_now, move_t = self._last_now, self._move_t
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
            tick.undo = (
                move.index,
                move.segments[move.index + 1].traj if move.index + 1 < len(move.segments) else None,
            )
            index = move.index
            try:
                q, tick.done, tick.stopped_for_end, tick.paused_at_rest, tick.progress = self._sample_move(move, move_t)
            except Exception as e:  # an IK sample that fails mid-path, a bad configuration...
                log.exception("move %s: sampling failed", move.name)
                tick.violation = f"could not compute the next configuration ({type(e).__name__}: {e})"
                break
            qs.append(q)
            if tick.done or tick.stopped_for_end or move.index != index or (seg_end is not None and t >= seg_end):
                break
        if qs:  # the batch's configurations through the actuator map and the limits in one call
            qa = np.array(qs)
            motors, ok = self.model.motors_within_limits(qa[:, TILT], qa[:, EXT], qa[:, KAPPA], qa[:, PHI])
            motors = np.asarray(motors, dtype=float)
            bus = self._to_bus(motors)
            for k, q in enumerate(qs):
                if not ok[k]:
                    ticks[k].violation = self._first_violation(q[None, :]) or "outside the limits"
                    del ticks[k + 1 :]
                    break
                ticks[k].cmd = (q, motors[k], bus[k])
        return ticks

    def _stop_check(
        self, refs: list[np.ndarray], refs2: list[np.ndarray], replies: list[float]
    ) -> Callable[[int, dict[int, ServoReading]], bool]:
        """For the bus thread: end the stream after a cycle whose readings the controller must act
        on at once — a hardware error or alert, torque off, a tripped watchdog, or a servo farther
        from the previous goal than the tracking limit (the tick's own check decides; this only
        makes sure it comes right after that cycle). Under ``--time-scale`` a servo between the
        previous goal and the one before it is not stopped for: a late goal may still be on its
        way there. Also notes when each cycle's reply came in (``replies``, monotonic)."""
        ids, limit = self.ids, self.tracking_limit_rad
        scaled = self.scaled_tracking

        def stop_after(k: int, readings: dict[int, ServoReading]) -> bool:
            replies.append(time.monotonic())
            ref, ref2 = refs[k], refs2[k]
            for j, i in enumerate(ids):
                r = readings.get(i)
                if r is None or r.hardware_error or r.alert or r.torque_enabled is False or r.watchdog_tripped:
                    return True
                x = r.position_rad
                if scaled:
                    lo, hi = min(ref[j], ref2[j]), max(ref[j], ref2[j])
                    if lo - x > limit or x - hi > limit:
                        return True
                elif abs(ref[j] - x) > limit:
                    return True
            return False

        return stop_after

    async def _stream_batch(self, t0: float) -> bool:
        """Plan a batch of ticks, stream it as one bus job (the bus thread paces the cycles), then
        finish each tick that went out. True when it was stopped before its end (``_interrupt``)."""
        ticks = self._plan_batch(t0)
        assert self._goals is not None
        cycles: list[dict[int, float]] = []
        refs: list[np.ndarray] = []  # each cycle's previous goals, for _stop_check
        refs2: list[np.ndarray] = []  # and the goals before those
        prev = self._goals
        prev2 = self._prev_goals if self._prev_goals is not None else prev
        for tk in ticks:
            g = tk.cmd[2] if tk.cmd is not None else prev  # a tick without new goals holds the last ones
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
        self._batch = self.bus.start_stream(
            cycles, due, self._stop_batch, self._stop_check(refs, refs2, replies), late_s
        )
        try:
            results = await self._batch
        finally:
            self._batch = None
        for k, (tk, (written, res)) in enumerate(zip(ticks, results, strict=False)):
            before = self._last_reply_m if k == 0 else (replies[k - 1] if k - 1 < len(replies) else None)
            self._finish_tick(tk, written, res, replies[k] if k < len(replies) else None, before)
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
        index, next_traj = tick.undo
        if move.index != index:
            move.index = index
            if index + 1 < len(move.segments):
                move.segments[index + 1].traj = next_traj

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
            self._set_fault("limit", f"move '{move.name}' would leave the limits: {tk.violation}")
        self._prev_goals = self._goals
        if tk.cmd is not None:
            self._cmd, self._cmd_motors, self._goals = tk.cmd
            self._move_progress = tk.progress
            if tk.paused_at_rest and self._status == MoveStatus.moving:
                self._status = MoveStatus.paused
        assert self._cmd is not None and self._goals is not None and self._cmd_motors is not None
        goals = self._goals
        t_written = tk.t_clock
        readings: dict[int, ServoReading] | None = None
        if isinstance(res, ServoMissing):
            for i in res.ids:
                self._online[i] = False
            self._set_fault("missing", f"servo(s) {self._roles(res.ids)} not answering")
        elif isinstance(res, ServoHardwareError):
            self._set_fault("hardware", self._hw_reason(res.id, res.bits))
        elif isinstance(res, BusError):
            self._bus_error(res)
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
            if self.scaled_tracking and not self._follower_stale:
                lead = t_written - float(at_monotonic(before)) if at_monotonic is not None and before else 0.0
                self._follower.write(t_written, self._cmd_motors, lead)
        went_out = readings is not None or fresh_write
        if readings is not None:
            self._bus_errors = 0
            self._readings = readings
            for i in self.ids:
                self._online[i] = i in readings
            tripped = self.scaled_tracking and any(r.watchdog_tripped for r in readings.values())
            if tripped:
                self._follower_stale = True  # the servos stopped at the trip: follow from what is read
            if self._check_readings(readings):
                self._meas_motors = self._axis_motors(readings)
                abs_err = np.abs(self._tracking_reference(t_written) - self._meas_motors)
                if self.scaled_tracking:
                    abs_err = self._scaled_tracking_error(readings, replied, abs_err, tripped)
                worst = int(np.argmax(abs_err))
                err = self._tracking_max = float(abs_err[worst])
                if err > self.tracking_limit_rad and self._status != MoveStatus.fault:
                    self._set_fault(
                        "tracking",
                        f"tracking error of servo {SERVO_ROLES[worst]} (id {self.ids[worst]}) is "
                        f"{math.degrees(err):.1f}° (limit {math.degrees(self.tracking_limit_rad):.1f}°)",
                    )
            else:
                self._follower_stale = True
        if went_out:
            self._goal_history.append((t_written, self._cmd_motors))
        # end of move bookkeeping
        move = self._move
        if move is not None:
            if self._status == MoveStatus.fault:
                self._end_move(move, ManipulatorFault(self._fault or "fault"))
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
            status=self._status,
            move=tk.move,
            fault=self._fault,
        )
        for cb in list(self._listeners):
            try:
                cb(rec)
            except Exception:
                log.exception("manipulator tick listener %r failed", cb)

    def _scaled_tracking_error(
        self, readings: dict[int, ServoReading], replied: float | None, ref_err: np.ndarray, tripped: bool = False
    ) -> np.ndarray:
        """Under ``--time-scale``: the smaller of the error against the previous goal and the
        distance from where healthy servos could be (``_Follower``) at the read's time.

        ``tripped``: the read shows a servo whose bus watchdog tripped (the host was quiet for
        longer than the watchdog: a loaded machine held the process up). That servo stopped at
        the trip, at some moment since the previous read, and took no goal after it (the bus
        re-arms it before the next write), so it is judged against every angle a healthy servo
        could have had since that read, not against a goal it was not allowed to follow — one
        tick of motion, X times more under ``--time-scale X``, than at scale 1, where the same
        stall costs a tenth of the limit. The follower then starts again from the angles read."""
        assert self._meas_motors is not None
        at_monotonic = getattr(self.clock, "at_monotonic", None)
        t_req_m = next(iter(readings.values())).t_s
        if at_monotonic is None:
            return ref_err
        t_req = float(at_monotonic(t_req_m))
        t_rx = float(at_monotonic(replied)) if replied is not None else t_req
        last_read, self._last_read_t = self._last_read_t, t_req
        if self._follower_stale or not self._follower.ready:
            err = ref_err
            if tripped and self._follower.ready and last_read is not None:
                self._follower.replied(t_rx)
                err = np.minimum(ref_err, self._follower.distance(self._meas_motors, last_read, t_rx))
            self._follower.reset(t_req, self._meas_motors, self._cmd_motors)
            self._follower_stale = False
            return np.asarray(err)
        self._follower.replied(t_rx)
        return np.asarray(np.minimum(ref_err, self._follower.distance(self._meas_motors, t_req, t_rx)))

    def _tracking_reference(self, t_read: float) -> np.ndarray:
        """The goal the servos have had a period to reach by ``t_read``: the newest goal written at
        least 3/4 of a period before (normally the previous tick's; after a tick that came early —
        a segment's end, a preempting retract — the one before it), else the oldest one kept."""
        assert self._cmd_motors is not None
        if not self._goal_history:
            return self._cmd_motors
        for t, motors in reversed(self._goal_history):
            if t_read - t >= 0.75 * self.period_s:
                return motors
        return self._goal_history[0][1]

    def _roles(self, ids: Iterable[int]) -> str:
        names = []
        for i in ids:
            names.append(f"{SERVO_ROLES[self.ids.index(i)]} (id {i})" if i in self.ids else f"id {i}")
        return ", ".join(names)

    def _hw_reason(self, sid: int, bits: int) -> str:
        return f"servo {self._roles([sid])} hardware error 0x{bits:02x} ({describe_hardware_error(bits)})"

    def _check_readings(self, readings: dict[int, ServoReading], raise_now: bool = False) -> bool:
        """True when every servo answered without a hardware error or alert; else fault."""
        missing = [i for i in self.ids if i not in readings]
        reason = None
        kind = None
        if missing:
            kind, reason = "missing", f"servo(s) {self._roles(missing)} not answering"
        else:
            for i in self.ids:
                r = readings[i]
                if r.hardware_error:
                    kind, reason = "hardware", self._hw_reason(i, r.hardware_error)
                    break
                if r.alert:
                    kind, reason = "hardware", f"servo {self._roles([i])} raised its alert bit"
                    break
                if r.torque_enabled is False and self._active:
                    kind, reason = "torque", f"servo {self._roles([i])} has torque off"
                    break
        if reason is None:
            return True
        if raise_now:
            raise ManipulatorFault(reason)
        assert kind is not None
        self._set_fault(kind, reason)
        return False

    def _bus_error(self, e: BusError) -> None:
        self._bus_errors += 1
        if self._bus_errors >= self.bus_error_ticks and self._status != MoveStatus.fault:
            self._set_fault("bus", f"bus error for {self._bus_errors} ticks in a row: {type(e).__name__}: {e}")

    def _set_fault(self, kind: str, reason: str) -> None:
        if self._status == MoveStatus.fault:
            return
        self._status = MoveStatus.fault
        self._fault = reason
        self._fault_kind = kind
        if self.on_fault is not None:
            try:
                self.on_fault(kind, reason)
            except Exception:
                log.exception("manipulator on_fault callback failed")

    def clear_fault(self) -> None:
        """Leave the fault state (after the cause is gone): the last safe goal stays commanded.
        Refused while the last read still shows a hardware error or a missing servo."""
        if self._status != MoveStatus.fault:
            return
        if not self._readings_ok():
            raise ManipulatorFault(f"cannot clear the fault: {self._current_servo_problem()}")
        self._status = MoveStatus.idle
        self._fault = None
        self._fault_kind = None

    async def reset_faults(self, reboot: bool = True) -> list[int]:
        """Recover from a servo fault: reboot every servo that reports a hardware error (the bus
        restores its multi-turn position), turn its torque back on, and leave the fault state
        holding the last safe goal. Returns the rebooted ids. Raises ManipulatorFault if a servo
        is still missing or still in error afterwards."""
        rebooted: list[int] = []
        if reboot:
            for i in self.ids:
                r = self._readings.get(i)
                if r is not None and (r.hardware_error or r.alert):
                    await self.bus.reboot(i, restore_multiturn=True)
                    rebooted.append(i)
            if rebooted:
                await self.bus.set_torque(True, rebooted)
        if self._active:
            await self.wait_ticks(2)  # fresh readings after the reboot
        if self._status == MoveStatus.fault:
            self.clear_fault()
        return rebooted

    def _readings_ok(self) -> bool:
        return self._current_servo_problem() is None

    def _current_servo_problem(self) -> str | None:
        for i in self.ids:
            if not self._online.get(i, False) or i not in self._readings:
                return f"servo {self._roles([i])} not answering"
            r = self._readings[i]
            if r.hardware_error:
                return self._hw_reason(i, r.hardware_error)
            if r.torque_enabled is False and self._active:
                return f"servo {self._roles([i])} has torque off"
        return None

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

    def _end_move(self, move: _Move, exc: BaseException | None) -> None:
        if self._move is move:
            self._move = None
            self._move_progress = None
        if self._status in (MoveStatus.moving, MoveStatus.paused):
            self._status = MoveStatus.idle
        if exc is None and move.on_complete is not None:
            move.on_complete()
        if not move.future.done():
            if exc is None:
                assert self._cmd is not None
                move.future.set_result(_arm_config(self._cmd))
            else:
                move.future.set_exception(exc)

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
            v = self._first_violation(qs)
            if v is not None:
                where = f" (segment {k + 1} of {len(segments)})" if len(segments) > 1 else ""
                raise LimitError(f"move '{name}' rejected{where}: {v}")

    def _first_violation(self, qs: np.ndarray) -> str | None:
        """The first limit violated along a sequence of configurations (None when all pass)."""
        ok = np.asarray(self.model.within_limits(qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]), dtype=bool)
        if ok.all():
            return None
        q = qs[int(np.argmin(ok))]
        msgs = list(self.model.limit_violations(q[TILT], q[EXT], q[KAPPA], q[PHI]))
        return msgs[0] if msgs else "outside the limits"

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
        if self._status == MoveStatus.fault:
            raise ManipulatorFault(f"cannot start '{name}': {self._fault}")
        if self._move is not None:
            raise ManipulatorBusy(f"cannot start '{name}': move '{self._move.name}' is running")
        self._validate(name, segments)
        fut: asyncio.Future[ArmConfig] = asyncio.get_running_loop().create_future()
        move = _Move(name=name, segments=segments, future=fut, on_complete=on_complete)
        self._move = move
        self._interrupt()
        self._move_progress = 0.0
        self._status = MoveStatus.moving
        return await fut

    def _current(self) -> np.ndarray:
        if self._cmd is None:
            raise ManipulatorBusy("the controller is not active")
        return self._cmd.copy()

    def _line(self, start: np.ndarray, goal: np.ndarray, limits: AxisLimits) -> _Segment:
        goal = goal.copy()
        goal[PHI] = shortest_phi(start[PHI], goal[PHI])
        if abs(goal[KAPPA]) < 1e-9 and abs(start[KAPPA]) < 1e-9:
            goal[PHI] = start[PHI]  # φ is undefined when straight: do not spin it
        return _Segment(LinePath(start, goal), limits)

    # ------------------------------------------------------------------ moves: API

    async def move_to(self, config: ArmConfig | Sequence[float], speed_factor: float = 1.0) -> ArmConfig:
        """Straight line in configuration space to ``config``."""
        start = self._current()
        self._forget_insertions()
        return await self._run_move("move_to", [self._line(start, _cfg(config), self._limits(speed_factor))])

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

    def _stow_segments(self, start: np.ndarray, limits: AxisLimits) -> list[_Segment]:
        """Straighten and pull the telescope in first, then tilt to the stowed configuration."""
        stowed = _cfg(self.model.stowed)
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
        if self._status == MoveStatus.fault:
            problem = self._current_servo_problem()
            if problem is None and self._bus_errors:
                problem = "the last bus transaction failed"
            if problem is not None:
                raise ManipulatorFault(f"emergency retract refused: {problem} (fault: {self._fault})")
            if self._fault_kind == "tracking" and self._meas_motors is not None:
                # the arm is where it was read, not where it was told to be: retract from there
                self._cmd = self._motors_to_config(self._meas_motors)
                self._cmd_motors = self._config_to_motors(self._cmd)
                self._goal_history.clear()  # the held goals were never reached: not a reference
                self._follower_stale = True
                self._goals = self._to_bus(self._cmd_motors)
                self._tracking_max = None
            self._status = MoveStatus.idle
            self._fault = None
            self._fault_kind = None
        factor = self.profile.limits.retract_speed_factor
        limits = self._limits(factor, allow_faster=True)
        t = self.move_time()
        segs: list[_Segment] = []
        start = self._current()
        old = self._move
        if old is not None and old.current.traj is not None:
            traj = old.current.traj
            # brake harder only where the servos can follow (no finite Profile Acceleration)
            traj.pause(t, decel_factor=factor if bool(np.all(np.isinf(self._motor_amax))) else 1.0)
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
        self._move = move
        self._interrupt()
        self._move_progress = 0.0
        self._status = MoveStatus.moving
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

    # ------------------------------------------------------------------ pause / resume / cancel

    def pause(self) -> bool:
        """Brake the current move to a stop and hold it there. False when nothing is moving (or
        the move is the emergency retract, which does not pause)."""
        move = self._move
        if move is None or move.paused or move.name == "emergency_retract":
            return False  # the failsafe is not paused (cancel() stops it)
        move.paused = True
        seg = move.current
        if seg.traj is not None:
            seg.traj.pause(self.move_time())
        self._interrupt()  # the batch under way was sampled unpaused
        return True

    def resume(self) -> bool:
        """Continue a paused move. False when nothing is paused."""
        move = self._move
        if move is None or not move.paused or move.cancelling:
            return False
        move.paused = False
        seg = move.current
        if seg.traj is not None and not seg.finish_on_stop:
            seg.traj.resume(self.move_time())
        if self._status == MoveStatus.paused:
            self._status = MoveStatus.moving
        self._interrupt()
        return True

    def cancel(self, reason: str = "cancelled") -> bool:
        """Brake to a stop and end the move with MoveCancelled. False when nothing is moving."""
        move = self._move
        if move is None:
            return False
        move.cancel_reason = reason
        move.cancelling = True
        seg = move.current
        if seg.traj is not None and not seg.traj.paused:
            seg.traj.pause(self.move_time())
        move.paused = True
        self._interrupt()
        return True
