"""The manipulator controller's core: its construction and the maps between bus angles, motor
angles and configurations.

:class:`ControllerCore` sets everything the controller holds in ``__init__``: the configuration
(tick and idle rates, batch lengths, motor speed and acceleration caps, the tracking limit) and
the state of the one streaming task (commanded and measured state, goals, the move under way, the
fault, the trajectory time base, listeners and waiters). The maps: a motor angle in the axis
frame ``q`` is ``direction·q + zero_offset_ticks·2π/4096`` on the bus (profile
``servos.<role>``), and the actuator map (``model.config_to_motors`` / ``motors_to_config``)
takes a configuration ``(tilt, extension, κ, φ)`` to the five motor angles and back.

:class:`~tiltx_mission.manipulator.controller.ManipulatorController` is built from layers, one
concern a module of this package, each a subclass of :class:`ControllerCore` sharing this one
state (its one owner is the event loop that runs the streaming task and the moves); the
controller's module docstring lists them."""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.clock import Clock, ScaledClock
from tiltx_mission.manipulator.errors import ManipulatorBusy
from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT
from tiltx_mission.messages import ArmConfig, ManipulatorState, MoveStatus
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile
from tiltx_mission.servo.bus import ServoBus, ServoReading

if TYPE_CHECKING:
    from tiltx_mission.manipulator.insertion import _Insertion
    from tiltx_mission.manipulator.planning import _Move
    from tiltx_mission.manipulator.streaming import TickRecord

log = logging.getLogger("tiltx_mission.manipulator.controller")
"""The controller's one logger, for all its modules (named as before the split: log filters and
tests that capture it keep working)."""


TICKS_PER_REV = 4096
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV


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
        # (imported here, not at the top: those modules build on this one)
        from tiltx_mission.manipulator.insertion import _CalibratedInsertions
        from tiltx_mission.manipulator.tracking import _Follower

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

    def _current(self) -> np.ndarray:
        if self._cmd is None:
            raise ManipulatorBusy("the controller is not active")
        return self._cmd.copy()
