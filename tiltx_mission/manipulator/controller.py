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
(:class:`ManipulatorBusy` otherwise), except :meth:`emergency_retract`, which preempts.

``pause()`` brakes to a stop on the path and holds; ``resume()`` continues; ``cancel()`` brakes
and ends the move with :class:`MoveCancelled`.

**Where things live.** :class:`ManipulatorController` (here: ``close`` and the state
snapshot) is built from layers, one concern a module of this package, sharing one state, and
holds its parts:

- :mod:`~tiltx_mission.manipulator.core` — construction (the configuration, the parts and the
  state);
- :mod:`~tiltx_mission.manipulator.maps` — :class:`~tiltx_mission.manipulator.maps.ArmMaps`, the
  maps bus angle ↔ motor angle ↔ configuration (a value, a part the layers hold as ``maps``);
- :mod:`~tiltx_mission.manipulator.streaming` — the lifecycle (bus I/O), the status (the one
  writer of it and of the active move: start, end, pause/resume/cancel, leaving a fault,
  ``reset_faults``), the streaming loop, its batches and the tick (sample, check, map, write,
  read, judge: its docstring has the details), the time-scale bound,
  :class:`~tiltx_mission.manipulator.streaming.TickRecord`, the listeners;
- :mod:`~tiltx_mission.manipulator.tracking` — :class:`~tiltx_mission.manipulator.tracking.TrackingJudge`
  (a part, ``judge``): the tracking error and watchdog-trip judgement (the follower under
  ``--time-scale``, the goals that went out), the bus thread's stop check;
- :mod:`~tiltx_mission.manipulator.faults` — :class:`~tiltx_mission.manipulator.faults.FaultMonitor`
  (a part, ``faults``): the fault state (reason, kind, failed bus transactions in a row), and the
  pure checks of a reading;
- :mod:`~tiltx_mission.manipulator.planning` — :class:`~tiltx_mission.manipulator.planning.MovePlanner`
  (a part, ``planner``, pure): every move's segments, checked against the limits and timed
  before it starts (a :class:`~tiltx_mission.manipulator.planning.MovePlan`);
- :mod:`~tiltx_mission.manipulator.moves` — the public moves, ``insert``/``retract``,
  ``emergency_retract``, ``lockout``, tip frames;
- :mod:`~tiltx_mission.manipulator.insertion` — the insertion paths (calibrated model or constant
  curvature) and :class:`~tiltx_mission.manipulator.insertion.Insertions` (a part: the insertions
  made, the calibrated tip frames remembered);
- :mod:`~tiltx_mission.manipulator.errors` — the exceptions.

The servo bus and its owner thread are :mod:`tiltx_mission.servo.bus`.
"""

from __future__ import annotations

import math

import numpy as np

from tiltx_mission.manipulator.maps import arm_config, as_config
from tiltx_mission.manipulator.moves import Moves
from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT
from tiltx_mission.messages import ArmConfig, ManipulatorState, MoveStatus, ServoState
from tiltx_mission.profile import SERVO_ROLES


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


class ManipulatorController(Moves):
    """Streams configuration-space moves to the servos; see the module docstring."""

    # ------------------------------------------------------------------ lifecycle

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

    # ------------------------------------------------------------------ state

    @property
    def fault(self) -> str | None:
        return self.faults.reason

    @property
    def commanded(self) -> ArmConfig | None:
        return None if self._cmd is None else arm_config(self._cmd)

    @property
    def measured(self) -> ArmConfig | None:
        if self._meas_motors is None:
            return None
        return arm_config(self.maps.motors_to_config(self._meas_motors))

    @property
    def tick_count(self) -> int:
        return self._tick_index

    @property
    def fault_kind(self) -> str | None:
        """missing, hardware, torque, bus, tracking, limit or internal (None without a fault)."""
        return self.faults.kind

    @property
    def is_stowed(self) -> bool:
        """At rest at ``model.stowed`` (commanded within ``stow_tolerance`` of tilt, extension,
        curvature; the measured motors within the tracking limit of the commanded ones)."""
        if self._cmd is None or self.move_name is not None or self.status not in (MoveStatus.idle, MoveStatus.holding):
            return False
        st = as_config(self.model.stowed)
        d = np.abs(self._cmd - st)
        tol = self.stow_tolerance
        if d[TILT] > tol[0] or d[EXT] > tol[1] or d[KAPPA] > tol[2]:
            return False
        return not (self._tracking_max is None or self._tracking_max > self.tracking_limit_rad)

    def state(self) -> ManipulatorState:
        """A snapshot for the supervisor and the dashboard (built once per tick and state change:
        the safety monitor, the log and the link all ask for it)."""
        key = (self._tick_index, self.status, self.move_name, self.faults.reason, self.move_progress)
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
                mq = self.maps.motors_to_config(self._meas_motors)
                T = np.asarray(self.model.fk(mq[TILT], mq[EXT], mq[KAPPA], mq[PHI]), dtype=float)
                tip = (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
                self._meas_cache = (key, arm_config(mq), tip, _quat_from_matrix(T[:3, :3]))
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
            status=self.status,
            move=self.move_name,
            move_progress=self.move_progress,
            commanded=self.commanded,
            measured=meas_cfg,
            tip_position_u_m=tip_p,
            tip_q_u=tip_q,
            tracking_error_rad=self._tracking_max,
            fault=self.faults.reason,
            fault_kind=self.faults.kind,
            servos=servos,
            stowed=self.is_stowed,
        )
