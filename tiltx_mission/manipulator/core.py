"""The manipulator controller's core: its construction.

:class:`ControllerCore` sets everything the controller holds in ``__init__``: the configuration
(tick and idle rates, batch lengths, motor speed and acceleration caps, the tracking limit), its
parts (:attr:`~ControllerCore.maps`, the bus ↔ motor ↔ configuration maps:
:mod:`~tiltx_mission.manipulator.maps`; :attr:`~ControllerCore.judge`, the tracking judgement:
:mod:`~tiltx_mission.manipulator.tracking`) and the state of the one streaming task (commanded and
measured state, goals, the move under way, the fault, the trajectory time base, listeners and
waiters).

:class:`~tiltx_mission.manipulator.controller.ManipulatorController` is built from layers, one
concern a module of this package, each a subclass of :class:`ControllerCore` sharing this one
state (its one owner is the event loop that runs the streaming task and the moves); the
controller's module docstring lists them."""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.clock import Clock, ScaledClock
from tiltx_mission.manipulator.faults import FaultMonitor
from tiltx_mission.manipulator.insertion import Insertions
from tiltx_mission.manipulator.maps import ArmMaps
from tiltx_mission.manipulator.planning import MovePlanner
from tiltx_mission.manipulator.tracking import TrackingJudge
from tiltx_mission.messages import ArmConfig, ManipulatorState, MoveStatus
from tiltx_mission.profile import HardwareProfile
from tiltx_mission.servo.bus import ServoBus, ServoReading

if TYPE_CHECKING:
    from tiltx_mission.manipulator.streaming import ActiveMove, TickRecord


class ControllerCore:
    """The controller's configuration, state and maps (see the module docstring)."""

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

        self.maps = ArmMaps.from_profile(profile, model)
        """Bus ↔ motor ↔ configuration (a value, shared by every part that maps or names a servo)."""
        self.ids: tuple[int, ...] = self.maps.ids
        vmax, amax = self.maps.motor_vmax_rad_s, self.maps.motor_amax_rad_s2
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
        # the follower's speed: each servo's Profile Velocity (0 = its no-load speed, ~103 rev/min)
        self.judge = TrackingJudge(
            self.ids,
            self.tracking_limit_rad,
            self.period_s,
            np.where(vmax > 0, vmax, 103.0 * 2 * math.pi / 60.0),
            scaled=self.scaled_tracking,
            at_monotonic=getattr(self.clock, "at_monotonic", None),
        )
        """The tracking judgement and its memory (the follower, the goals that went out)."""
        # A servo with a Profile Acceleration A re-plans a trapezoid to every new goal, so it follows
        # a goal moving at speed v with a steady lag of v²/2A. Keep that lag within half the tracking
        # limit: v ≤ √(A · limit). (Streaming wants A = 0, "unlimited": the host shapes the motion.)
        lag_cap = np.sqrt(amax * self.tracking_limit_rad)
        self.motor_speed_cap_rad_s = np.minimum(self.motor_speed_margin * vmax, lag_cap)
        self.motor_accel_cap_rad_s2 = self.motor_speed_margin * amax
        self.planner = MovePlanner(
            self.maps,
            profile,
            period_s=self.period_s,
            motor_speed_cap_rad_s=self.motor_speed_cap_rad_s,
            motor_accel_cap_rad_s2=self.motor_accel_cap_rad_s2,
            ik_tolerance_m=self.ik_tolerance_m,
        )
        """Plans and checks moves (pure: it returns them)."""

        self._configured = False
        self._active = False
        self._task: asyncio.Task[None] | None = None
        self._stop = False
        self._motion = MoveStatus.disabled  # what the stream does; the status shows a fault over it
        self.faults = FaultMonitor(self.bus_error_ticks, self._fault_entered)
        """The fault state (reason, kind, failed bus transactions in a row)."""
        self._cmd: np.ndarray | None = None
        self._cmd_motors: np.ndarray | None = None
        self._goals: np.ndarray | None = None
        self._prev_goals: np.ndarray | None = None  # the bus goals written before ``_goals``
        self._last_reply_m: float | None = None  # when the last reply of a batch came in (monotonic)
        self._meas_motors: np.ndarray | None = None
        self._readings: dict[int, ServoReading] = {}
        self._online: dict[int, bool] = {i: False for i in self.ids}
        self._tracking_max: float | None = None  # the largest |goal − measured| of the last read (rad)
        self._move: ActiveMove | None = None
        self._lockout: str | None = None  # set once by a failsafe: only emergency_retract moves
        self._move_progress: float | None = None
        self._insertions = Insertions()  # the insertions made, the calibrated tip frames remembered
        self._listeners: list[Callable[[TickRecord], None]] = []
        self._tick_index = 0
        self._tick_waiters: list[tuple[int, asyncio.Future[None]]] = []
        self.max_step_periods = 2.0
        self._last_now: float | None = None
        self._move_t = 0.0
        self.last_goal_time: float | None = None
        """Clock time at which the last goals went out on the bus (when the bus and clock tell)."""
        self._last_written: float | None = None
        self.last_tick_time: float | None = None
        self.overruns = 0
        self.on_fault: Callable[[str, str], None] | None = None
        """Called with (kind, reason) when the controller enters a fault (from its tick: keep it
        short). The supervisor uses it to run its safety rules at once."""

    def _fault_entered(self, kind: str, reason: str) -> None:
        if self.on_fault is not None:
            self.on_fault(kind, reason)
