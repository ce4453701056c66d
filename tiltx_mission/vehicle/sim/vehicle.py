"""A PX4-like multirotor on MAVLink/UDP that the real MAVSDK core flies as it would PX4 SITL.

What it does, as PX4 does (see ``shared/notes/mavsdk.md``):

* HEARTBEAT at 1 Hz from ``system_id`` / component 1, MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR,
  ``base_mode`` with CUSTOM_MODE_ENABLED (+ SAFETY_ARMED when armed), PX4 custom modes;
* streams SYS_STATUS (sensor health bits incl. GPS and PREARM_CHECK), GLOBAL_POSITION_INT,
  LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, EXTENDED_SYS_STATE, BATTERY_STATUS,
  GPS_RAW_INT; HOME_POSITION and AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE;
  MAV_CMD_SET_MESSAGE_INTERVAL is honoured;
* every COMMAND_LONG / COMMAND_INT gets one COMMAND_ACK; handlers are idempotent (MAVSDK retries
  with the same command: arming an armed vehicle is ACCEPTED);
* parameters (PARAM_SET echoed with PARAM_VALUE, PARAM_REQUEST_READ / _LIST), e.g.
  MIS_TAKEOFF_ALT for takeoff, COM_DISARM_LAND, RTL_RETURN_ALT — see :data:`DEFAULT_PARAMS`;
* modes: TAKEOFF climbs to MIS_TAKEOFF_ALT then switches to HOLD; HOLD brakes and holds;
  DO_REPOSITION flies to a global position and holds there (mode stays HOLD); OFFBOARD needs a
  fresh SET_POSITION_TARGET_LOCAL_NED and falls back to HOLD when they stop for COM_OF_LOSS_T;
  LAND descends, detects the touchdown and auto-disarms after COM_DISARM_LAND; RTL returns
  (climbing to RTL_RETURN_ALT unless within RTL_MIN_DIST of home) and lands there, reporting
  RETURN_TO_LAUNCH until landed as PX4 ≥ 1.14 does; disarm is refused in the air; an armed vehicle that does not take off disarms after
  COM_DISARM_PRFLT; low battery warns, critical battery returns home, position loss in the air
  descends (reported as LAND, as PX4's Descend is);
* EKF2's position sources (:mod:`.positioning`): GPS and external vision (ODOMETRY /
  VISION_POSITION_ESTIMATE as PX4 fuses them, by EKF2_EV_CTRL, EKF2_GPS_CTRL, EKF2_HGT_REF), the
  EV timeout, dead reckoning and the position loss; SET_GPS_GLOBAL_ORIGIN; the reboot
  (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) that applies the reboot-only parameters; ESTIMATOR_STATUS;
  HIL_STATE_QUATERNION (the ground truth) on request;
* point-mass dynamics with a position controller (:mod:`.dynamics`), with disturbances.

Time: dynamics, battery and the PX4 timers above run on simulated time, ``time_scale`` times
faster than the wall clock. Heartbeats and telemetry keep their wall-clock rates and the
link-related timeouts (offboard loss, link drops, ack delays) are wall-clock seconds, so MAVSDK
stays connected whatever the scale.

Threading: :meth:`SimVehicle.start` runs everything in one daemon thread (the caller's asyncio
loop is never blocked); every public method is thread-safe.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import select
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mav

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.geo import global_to_ned, ned_to_global
from tiltx_mission.vehicle.px4_modes import MAIN_AUTO, decode_set_mode, encode_custom_mode
from tiltx_mission.vehicle.sim.dynamics import PointMass, Setpoint, euler_to_quaternion
from tiltx_mission.vehicle.sim.faults import VehicleFault
from tiltx_mission.vehicle.sim.links import UdpLink, parse_link_url
from tiltx_mission.vehicle.sim.mavlink_extra import MAVLINK_MSG_ID_CURRENT_MODE, MAVLink_current_mode_message
from tiltx_mission.vehicle.sim.pilot_sticks import CENTRED, STICK_MODES, StickModel, Sticks
from tiltx_mission.vehicle.sim.positioning import Ekf2Positioning

log = logging.getLogger(__name__)

DEFAULT_HOME = (47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (Zurich), latitude/longitude deg, altitude AMSL m."""

DEFAULT_HOME_ALT_CORRECTIONS: tuple[tuple[float, float], ...] = ((6.0, 1.3), (16.0, 1.4))
"""PX4's home altitude correction after takeoff (commander ``HomePosition.cpp``): for 120 s after
takeoff PX4 compares the barometer, the GPS altitude and the integrated GPS vertical velocity and,
when they disagree by more than 1 m, moves home (``alt -= offset``, ``z += offset``) in a step.
Here: (simulated seconds after takeoff, offset m) pairs, applied on every flight. SIH was seen
moving home by up to 4.7 m in steps of a metre or more."""

HOME_CORRECTION_WINDOW_S = 120.0  # kHomePositionCorrectionTimeWindow
HOME_CORRECTION_MIN_M = 1.0  # kAltitudeDifferenceThreshold

PX4_MODE_NAMES: dict[FlightMode, str] = {
    FlightMode.manual: "Manual",
    FlightMode.altctl: "Altitude",
    FlightMode.posctl: "Position",
    FlightMode.mission: "Mission",
    FlightMode.hold: "Hold",
    FlightMode.return_to_launch: "Return",
    FlightMode.acro: "Acro",
    FlightMode.offboard: "Offboard",
    FlightMode.stabilized: "Stabilized",
    FlightMode.takeoff: "Takeoff",
    FlightMode.land: "Land",
}
"""PX4's names of its modes in "Switching to X is currently not available" (``lib/modes/ui.hpp``)."""

PREVENTS_ARMING = frozenset((FlightMode.return_to_launch, FlightMode.land))
"""Modes PX4 does not go back to after a disarm (``mode_req_prevent_arming``; takeoff neither)."""

MAV_RESULT_UNSUPPORTED_MAV_FRAME = 9  # PX4 VEHICLE_CMD_RESULT_UNSUPPORTED_MAV_FRAME
MAV_CMD_ACTUATOR_TEST = 310
ACTUATOR_TEST_MAX_S = 3.0  # Commander::handleCommandActuatorTest caps the timeout at 3000 ms
COMP_ID_MISSIONPLANNER = 190  # PX4 prints a mode refusal only to a command from this component
GCS_HEARTBEAT_TIMEOUT_S = 2.5  # telemetry_status HEARTBEAT_TIMEOUT_US: STATUSTEXT only to a link with a GCS

# name → (value, MAV_PARAM_TYPE)
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "MIS_TAKEOFF_ALT": (2.5, mav.MAV_PARAM_TYPE_REAL32),
    "MPC_TKO_SPEED": (1.5, mav.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_CRUISE": (5.0, mav.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, mav.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, mav.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": (0.7, mav.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_ALT1": (10.0, mav.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": (30.0, mav.MAV_PARAM_TYPE_REAL32),
    "RTL_MIN_DIST": (10.0, mav.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_LAND": (2.0, mav.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_PRFLT": (10.0, mav.MAV_PARAM_TYPE_REAL32),
    "COM_OF_LOSS_T": (1.0, mav.MAV_PARAM_TYPE_REAL32),
    "BAT_LOW_THR": (0.15, mav.MAV_PARAM_TYPE_REAL32),
    "BAT_CRIT_THR": (0.07, mav.MAV_PARAM_TYPE_REAL32),
    "NAV_ACC_RAD": (2.0, mav.MAV_PARAM_TYPE_REAL32),
    "COM_LOW_BAT_ACT": (3, mav.MAV_PARAM_TYPE_INT32),
    "SYS_AUTOSTART": (10040, mav.MAV_PARAM_TYPE_INT32),
    "COM_MOT_TEST_EN": (1, mav.MAV_PARAM_TYPE_INT32),
    "COM_FAIL_ACT_T": (5.0, mav.MAV_PARAM_TYPE_REAL32),
    "COM_ARM_WO_GPS": (1, mav.MAV_PARAM_TYPE_INT32),
    "NAV_DLL_ACT": (0, mav.MAV_PARAM_TYPE_INT32),
    "COM_DL_LOSS_T": (10, mav.MAV_PARAM_TYPE_INT32),
    "COM_OBC_LOSS_T": (5.0, mav.MAV_PARAM_TYPE_REAL32),
    # EKF2's position sources (PX4's defaults: GPS, barometer height, no external vision);
    # see :mod:`.positioning`
    "EKF2_EV_CTRL": (0, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_GPS_CTRL": (7, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_HGT_REF": (1, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_BARO_CTRL": (1, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_MAG_TYPE": (0, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_EV_DELAY": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_EV_NOISE_MD": (0, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_EV_QMIN": (0, mav.MAV_PARAM_TYPE_INT32),
    "EKF2_EVP_NOISE": (0.1, mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_EVA_NOISE": (0.1, mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_EV_POS_X": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_EV_POS_Y": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_EV_POS_Z": (0.0, mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_NOAID_TOUT": (5_000_000, mav.MAV_PARAM_TYPE_INT32),
    "COM_POS_FS_EPH": (5.0, mav.MAV_PARAM_TYPE_REAL32),
}

# Default stream rates, Hz of wall-clock time (PX4's "onboard" link is of this order).
DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 15.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 15.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 15.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    MAVLINK_MSG_ID_CURRENT_MODE: 0.5,
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: 0.0,  # ground truth, off until asked for (SIH's display link)
}
_ON_REQUEST = (mav.MAVLINK_MSG_ID_HOME_POSITION, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)

_STANDARD_MODE = {  # MAV_STANDARD_MODE of PX4's modes (mode_util::getStandardModeFromNavState)
    FlightMode.posctl: 1,
    FlightMode.altctl: 4,
    FlightMode.return_to_launch: 5,
    FlightMode.mission: 6,
    FlightMode.land: 7,
    FlightMode.takeoff: 8,
}

TICK_S = 0.02  # wall-clock period of the simulation loop
REBOOT_SILENCE_S = 1.5  # wall seconds a rebooting PX4 says nothing
MAX_STEP_S = 0.01  # largest integration step, simulated seconds


@dataclass
class ReceivedCommand:
    """A command the vehicle received (for tests and the log): MAV_CMD number and params."""

    wall_time: float
    command: int
    params: tuple[float, ...]
    result: int | None


def _int(x: float) -> int:
    """A MAVLink float parameter as an integer (NaN, MAVSDK's "unset", → 0)."""
    return int(x) if math.isfinite(x) else 0


class SimVehicle:
    """The simulated vehicle. ``outputs``: MAVLink URLs (see :mod:`.links`), e.g.
    ``["udpout://127.0.0.1:14540", "udpout://127.0.0.1:14550"]`` for MAVSDK and QGC.

    ``home``: (latitude_deg, longitude_deg, altitude_amsl_m); the local NED origin is home.
    ``gust_accel_m_s2``: standard deviation of the default turbulence (0 for a perfect hold).
    ``faults``: specs or :class:`VehicleFault` objects to apply at their ``at_s``.
    ``params``: PX4 parameter overrides (see :data:`DEFAULT_PARAMS`).
    ``heartbeat_hz``: the HEARTBEAT rate in the vehicle's own time, 1 Hz as PX4's (its streams run
    on PX4's clock: under ``PX4_SIM_SPEED_FACTOR`` k it beats k times a wall second). Under
    ``time_scale`` k the wall rate is ``heartbeat_hz * k``, at most 50 Hz. MAVSDK discovers a
    vehicle and reports health on heartbeats, so a test may ask for a few Hz to connect sooner.
    ``heartbeat_on_change``: also send a heartbeat at once when the mode or the arming state
    changes. PX4 does not (its armed state and mode reach MAVSDK only with the next heartbeat),
    and neither does this vehicle by default; True only for a test that needs to see a mode
    shorter than a heartbeat period.
    """

    def __init__(
        self,
        outputs: Sequence[str] = ("udpout://127.0.0.1:14540",),
        *,
        system_id: int = 1,
        time_scale: float = 1.0,
        home: tuple[float, float, float] = DEFAULT_HOME,
        gust_accel_m_s2: float = 0.05,
        seed: int = 0,
        faults: Iterable[VehicleFault | str] = (),
        params: dict[str, float] | None = None,
        heartbeat_hz: float = 1.0,
        heartbeat_on_change: bool = False,
        stream_rate_scale: float = 1.0,
        home_alt_corrections: Sequence[tuple[float, float]] = DEFAULT_HOME_ALT_CORRECTIONS,
    ) -> None:
        if not 1 <= system_id <= 254:
            raise ValueError("system_id must be 1..254")
        if not time_scale > 0:
            raise ValueError("time_scale must be positive")
        if not outputs:
            raise ValueError("at least one MAVLink output is needed")
        if not 0.05 <= heartbeat_hz <= 50:
            raise ValueError("heartbeat_hz must be 0.05..50")
        self._heartbeat_period_s = 1.0 / min(50.0, heartbeat_hz * time_scale)  # wall seconds
        self._heartbeat_on_change = heartbeat_on_change
        self.urls = [parse_link_url(u) for u in outputs]
        self.system_id = system_id
        self.time_scale = float(time_scale)
        # ``home`` is also the fixed origin of the local frame (PX4's EKF origin); PX4's home
        # position (HOME_POSITION) is _home_ned in that frame and moves as PX4's does.
        self.home = (float(home[0]), float(home[1]), float(home[2]))
        self._home_ned = [0.0, 0.0, 0.0]
        self._home_alt_corrections = sorted((float(t), float(o)) for t, o in home_alt_corrections)
        self._corrections_left: list[tuple[float, float]] = []
        self._takeoff_at: float | None = None
        self.home_updates = 0
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._links: list[UdpLink] = []
        self.params: dict[str, tuple[float, int]] = dict(DEFAULT_PARAMS)
        for k, v in (params or {}).items():
            self.params[k] = (float(v), self.params.get(k, (0.0, mav.MAV_PARAM_TYPE_REAL32))[1])
        self.body = PointMass(gust_accel_m_s2=gust_accel_m_s2, seed=seed)
        self.positioning = Ekf2Positioning(lambda name: self.params[name][0], seed=seed)
        self.positioning.origin_set = self.positioning.gps_pos_enabled
        # Vehicle state (all under _lock).
        self.sim_time_s = 0.0
        self._mode = FlightMode.hold
        self._intended = FlightMode.hold  # PX4's user intention (CURRENT_MODE.intended_custom_mode)
        self._after_disarm = FlightMode.hold  # PX4's _nav_state_after_disarming
        self._failsafe_action: FlightMode | None = None
        self._failsafe_at: float | None = None  # when the delayed failsafe action starts (sim time)
        self._second_acks: list[tuple[float, mav.MAVLink_message]] = []
        self._armed = False
        self._in_air = False
        self._landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self._target: list[float | None] = [0.0, 0.0, 0.0]
        self._target_yaw: float | None = None
        self._rtl_phase = ""
        self._rtl_alt = 0.0
        self._armed_at = 0.0
        self._touchdown_at: float | None = None
        self._battery = 1.0
        self._battery_drain_per_s = 1.0 / 900.0  # a 15 min flight
        self._battery_warned = ""
        self._gps_ok = True
        self._gps_restore_at: float | None = None
        self._position_lost_at: float | None = None
        self._deny_arm = False
        self._link_down_until = 0.0
        self._ack_delay_s = 0.0
        self._drop_acks: set[int] | None = set()  # None = drop all
        self._delayed: list[tuple[float, mav.MAVLink_message]] = []
        self._cmd_src_component = 0
        self._gcs_heartbeat_wall: float | None = None  # last GCS heartbeat (None: never one)
        self._gcs_heartbeat_on: dict[int, float] = {}  # id(link) → wall time of its last GCS heartbeat
        self._gcs_lost = True  # PX4 starts with no GCS connection
        self._obc_heartbeat_wall: float | None = None
        self._obc_lost = False
        self._offboard_sp: tuple[float, float, float, float | None] | None = None
        self._offboard_sp_wall = -math.inf
        self._sticks = CENTRED  # the pilot's sticks (MANUAL_CONTROL or pilot_sticks), for the manual modes
        self._sticks_wall = -math.inf
        self._stick_model = StickModel()
        # under a time scale the streams may run faster too (PX4's rates are of its own time), up to 50 Hz
        if not stream_rate_scale > 0:
            raise ValueError("stream_rate_scale must be positive")
        self._stream_rate_scale = float(stream_rate_scale)
        self._intervals: dict[int, float] = {
            k: 1.0 / min(50.0, max(v, v * stream_rate_scale)) if v > 0 else math.inf
            for k, v in DEFAULT_RATES_HZ.items()
        }
        self._next_send: dict[int, float] = {}
        self._next_heartbeat = 0.0
        self._hb_key: tuple[FlightMode, bool] | None = None
        self._pending_requests: set[int] = set()
        self._status_texts: list[tuple[int, str]] = []
        self._scheduled: list[VehicleFault] = []
        self.received_commands: collections.deque[ReceivedCommand] = collections.deque(maxlen=10_000)
        self._motor_test: dict[int, tuple[float, float]] = {}  # motor → (throttle, until sim time)
        self._t_boot_wall = time.monotonic()
        self._reboots = 0
        self._reboot_at: float | None = None
        self._position_was_valid = True
        for f in faults:
            self.inject(f)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> SimVehicle:
        if self._thread is not None:
            raise RuntimeError("SimVehicle already started")
        self._links = []
        try:
            for url in self.urls:
                self._links.append(UdpLink(url, self.system_id))
        except BaseException:
            for link in self._links:
                link.close()
            raise
        self._t_boot_wall = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"sim-vehicle-{self.system_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for link in self._links:
            link.close()
        self._links = []

    def __enter__(self) -> SimVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ observers (thread-safe)

    @property
    def mode(self) -> FlightMode:
        with self._lock:
            return self._mode

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._armed

    @property
    def in_air(self) -> bool:
        with self._lock:
            return self._in_air

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        with self._lock:
            p = self.body.position
            return (p[0], p[1], p[2])

    @property
    def estimated_position_ned_m(self) -> tuple[float, float, float]:
        """Where PX4's estimate puts the vehicle (the truth plus the estimate's error: the EV
        pose's error when flying on external vision, drift while dead-reckoning)."""
        with self._lock:
            e = self._est_pos()
            return (e[0], e[1], e[2])

    @property
    def position_valid(self) -> bool:
        """PX4's local position is valid (LOCAL_POSITION_NED is sent)."""
        with self._lock:
            return self.positioning.position_valid

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        with self._lock:
            v = self.body.velocity
            return (v[0], v[1], v[2])

    @property
    def home_ned_m(self) -> tuple[float, float, float]:
        """PX4's home now (HOME_POSITION x, y, z) in the fixed local frame; it moves with PX4's
        home altitude corrections after takeoff and is set again at arming and takeoff."""
        with self._lock:
            h = self._home_ned
            return (h[0], h[1], h[2])

    @property
    def home_position(self) -> tuple[float, float, float]:
        """PX4's home now as (latitude_deg, longitude_deg, altitude_amsl_m)."""
        with self._lock:
            return ned_to_global(*self.home, *self._home_ned)

    @property
    def intended_mode(self) -> FlightMode:
        """The mode PX4's user intention holds (differs from :attr:`mode` during a failsafe)."""
        with self._lock:
            return self._intended

    @property
    def battery_remaining(self) -> float:
        with self._lock:
            return self._battery

    @property
    def motor_test_throttle(self) -> dict[int, float]:
        """Motors spinning in a PX4 motor test now: motor number (1-based) → throttle 0..1."""
        with self._lock:
            t = self.sim_time_s
            return {m: thr for m, (thr, until) in self._motor_test.items() if t < until and thr > 0}

    def set_param(self, name: str, value: float) -> None:
        """Set a PX4 parameter as a PARAM_SET would (integers rounded)."""
        with self._lock:
            ptype = self.params[name][1]
            self.params[name] = (float(value) if ptype == mav.MAV_PARAM_TYPE_REAL32 else float(round(value)), ptype)

    def param(self, name: str) -> float:
        with self._lock:
            return self.params[name][0]

    @property
    def reboots(self) -> int:
        """How many times PX4 was rebooted (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)."""
        with self._lock:
            return self._reboots

    def commands_received(self, command: int | None = None) -> list[ReceivedCommand]:
        with self._lock:
            return [c for c in self.received_commands if command is None or c.command == command]

    # ------------------------------------------------------------------ faults and disturbances

    def inject(self, fault: VehicleFault | str) -> None:
        """Apply a fault now, or at its ``at_s`` (simulated seconds since start)."""
        f = VehicleFault.parse(fault) if isinstance(fault, str) else fault
        with self._lock:
            if f.at_s is not None and f.at_s > self.sim_time_s:
                self._scheduled.append(f)
                self._scheduled.sort(key=lambda x: x.at_s or 0.0)
            else:
                self._apply_fault(f)

    def deny_arm(self, deny: bool = True) -> None:
        with self._lock:
            self._deny_arm = deny

    def set_gps(self, ok: bool, for_s: float | None = None) -> None:
        """GPS fix and position estimate on/off; ``for_s``: restore after this many sim seconds."""
        with self._lock:
            self._gps_ok = ok
            self._gps_restore_at = None if ok or for_s is None else self.sim_time_s + for_s
            if not ok:
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "GPS lost: no global position")
            self._update_position(0.0)

    def set_battery(self, remaining: float) -> None:
        with self._lock:
            self._battery = max(0.0, min(1.0, remaining))
            self._battery_warned = ""

    def set_battery_drain(self, fraction_per_s: float) -> None:
        with self._lock:
            self._battery_drain_per_s = max(0.0, fraction_per_s)

    def drop_link(self, wall_s: float) -> None:
        """Send and receive nothing for ``wall_s`` seconds of wall-clock time."""
        with self._lock:
            self._link_down_until = time.monotonic() + wall_s

    def pilot_set_mode(self, mode: FlightMode | str) -> None:
        """The safety pilot (RC switch) or another ground station changes the mode."""
        m = FlightMode(mode)
        with self._lock:
            self._set_mode(m, "user")
            self._statustext(mav.MAV_SEVERITY_INFO, f"RC: mode {m.value}")

    STICKS_STALE_S = 1.0
    """Wall seconds after which sticks no longer renewed count as centred."""

    def pilot_sticks(self, sticks: Sticks) -> None:
        """The pilot's sticks now (as MANUAL_CONTROL from an RC or a joystick would set them):
        they fly the manual modes (POSCTL, ...; :mod:`.pilot_sticks`)."""
        with self._lock:
            self._sticks = sticks
            self._sticks_wall = time.monotonic()

    def pilot_arm(self, arm: bool = True) -> bool:
        """The pilot's arm switch on the RC; True when the vehicle is (dis)armed as asked."""
        with self._lock:
            if arm:
                return self._arm()[0] == mav.MAV_RESULT_ACCEPTED
            if self._armed and not self._in_air:
                self._disarm("Disarmed by RC")
            return not self._armed

    @property
    def sticks(self) -> Sticks:
        with self._lock:
            return self._live_sticks()

    def _live_sticks(self) -> Sticks:
        return self._sticks if time.monotonic() - self._sticks_wall < self.STICKS_STALE_S else CENTRED

    def set_ack_delay(self, wall_s: float) -> None:
        with self._lock:
            self._ack_delay_s = max(0.0, wall_s)

    def drop_acks(self, command: int | None = None) -> None:
        """Stop acknowledging ``command`` (a MAV_CMD number), or every command if None."""
        with self._lock:
            if command is None:
                self._drop_acks = None
            elif self._drop_acks is not None:
                self._drop_acks.add(command)

    def restore_acks(self) -> None:
        with self._lock:
            self._drop_acks = set()
            self._ack_delay_s = 0.0

    def set_disturbance(
        self,
        force_ned_n: Sequence[float] | None = None,
        wind_ned_m_s: Sequence[float] | None = None,
        gust_accel_m_s2: float | None = None,
    ) -> None:
        """External force (N, local NED; e.g. the arm's reaction), wind (m/s) and turbulence.
        Arguments left None keep their current value."""
        with self._lock:
            if force_ned_n is not None:
                self.body.force_ned_n = (float(force_ned_n[0]), float(force_ned_n[1]), float(force_ned_n[2]))
            if wind_ned_m_s is not None:
                self.body.wind_ned_m_s = (float(wind_ned_m_s[0]), float(wind_ned_m_s[1]), float(wind_ned_m_s[2]))
            if gust_accel_m_s2 is not None:
                self.body.gust_accel_m_s2 = max(0.0, float(gust_accel_m_s2))

    def _apply_fault(self, f: VehicleFault) -> None:
        log.info("sim vehicle %d: fault %s at t=%.2f s", self.system_id, f, self.sim_time_s)
        k, v = f.kind, f.value
        if k == "deny-arm":
            self.deny_arm(True)
        elif k == "allow-arm":
            self.deny_arm(False)
        elif k == "gps-loss":
            self.set_gps(False, v)
        elif k == "gps-restore":
            self.set_gps(True)
        elif k == "battery":
            self.set_battery(v)
        elif k == "battery-drain":
            self.set_battery_drain(v)
        elif k == "link-drop":
            self.drop_link(v)
        elif k == "pilot-mode":
            self.pilot_set_mode(v)
        elif k == "slow-acks":
            self.set_ack_delay(v)
        elif k == "no-acks":
            self.drop_acks(v)
        elif k == "acks":
            self.restore_acks()
        elif k == "force":
            self.set_disturbance(force_ned_n=v)
        elif k == "wind":
            self.set_disturbance(wind_ned_m_s=v)
        elif k == "gusts":
            self.set_disturbance(gust_accel_m_s2=v)
        else:  # pragma: no cover - VehicleFault.parse guards the kinds
            raise ValueError(f"unknown fault {k}")

    # ------------------------------------------------------------------ the loop

    def _run(self) -> None:
        last = time.monotonic()
        next_tick = last
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, next_tick - now)
            try:
                readable, _, _ = select.select(self._links, [], [], timeout)
            except (OSError, ValueError):
                break
            for link in readable:
                msgs = link.receive()
                if time.monotonic() < self._link_down_until:
                    continue
                for m in msgs:
                    try:
                        self._handle(link, m)
                    except Exception:  # a bad message must not kill the vehicle
                        log.exception("sim vehicle: error handling %s", m.get_type())
            now = time.monotonic()
            if now >= next_tick:
                with self._lock:
                    dt_sim = min((now - last) * self.time_scale, 1.0)
                    last = now
                    self._step(dt_sim)
                    self._link_checks(now)
                    self._send_due(now)
                next_tick += TICK_S
                if next_tick < now:
                    next_tick = now + TICK_S

    def _step(self, dt: float) -> None:
        t_end = self.sim_time_s + dt
        while self._scheduled and (self._scheduled[0].at_s or 0.0) <= t_end:
            self._apply_fault(self._scheduled.pop(0))
        n = max(1, math.ceil(dt / MAX_STEP_S))
        h = dt / n
        for _ in range(n):
            self.sim_time_s += h
            self._update_position(h)
            self._logic()
            self.body.step(h, self._setpoint(h))
        if self._armed:
            self._battery = max(0.0, self._battery - self._battery_drain_per_s * dt)

    # ------------------------------------------------------------------ PX4 behaviour

    def _p(self, name: str) -> float:
        return self.params[name][0]

    def _est_pos(self) -> list[float]:
        """PX4's estimate of the position (the truth plus the estimate's error)."""
        p, e = self.body.position, self.positioning.error_m
        return [p[0] + e[0], p[1] + e[1], p[2] + e[2]]

    @property
    def _pos_ok(self) -> bool:
        return self.positioning.position_valid

    def _update_position(self, dt: float) -> None:
        """EKF2's estimate for this step (:mod:`.positioning`), and the position loss it makes."""
        self.positioning.update(self.sim_time_s, time.monotonic(), dt, self.body.position, self._gps_ok)
        valid = self.positioning.position_valid
        if valid != self._position_was_valid:
            self._position_was_valid = valid
            if valid:
                self._position_lost_at = None
            else:
                self._position_lost_at = self.sim_time_s
                if not self._gps_ok or not self.positioning.gps_pos_enabled:
                    self._statustext(mav.MAV_SEVERITY_CRITICAL, "Local position estimate invalid")

    def _set_mode(self, mode: FlightMode, source: str = "user") -> None:
        """Enter ``mode``. ``source``: "user" (a command, the pilot: PX4's user intention follows
        and a pending failsafe is overridden), "px4" (PX4's own change of the intention: takeoff
        done, the mode after a disarm) or "failsafe" (the intention stays; CURRENT_MODE shows
        both)."""
        if source != "failsafe":
            self._intended = mode
            if mode not in PREVENTS_ARMING and mode != FlightMode.takeoff:
                self._after_disarm = mode
            if source == "user":
                self._failsafe_action = None
                self._failsafe_at = None
        self._pending_requests.add(MAVLINK_MSG_ID_CURRENT_MODE)
        if mode == self._mode and mode != FlightMode.hold:
            return
        self._stick_model.reset()
        pos = self._est_pos()
        if mode in (FlightMode.hold, FlightMode.posctl):
            # Brake and hold where the vehicle stops (PX4 plans a braking distance).
            v = self.body.velocity
            self._target = [pos[0] + v[0] * 0.6, pos[1] + v[1] * 0.6, min(0.0, pos[2] + v[2] * 0.3)]
            if not self._in_air:
                self._target[2] = 0.0
            self._target_yaw = self.body.yaw
        elif mode == FlightMode.altctl:
            self._target = [None, None, pos[2]]
        elif mode in (FlightMode.manual, FlightMode.stabilized, FlightMode.acro):
            self._target = [None, None, None]
        elif mode == FlightMode.land:
            self._target = [pos[0], pos[1], None]
        elif mode == FlightMode.return_to_launch:
            self._rtl_phase = "climb"
        self._mode = mode

    def _logic(self) -> None:
        t = self.sim_time_s
        pos, vel = self.body.position, self.body.velocity
        if self._gps_restore_at is not None and t >= self._gps_restore_at:
            self.set_gps(True)
            self._statustext(mav.MAV_SEVERITY_INFO, "GPS fix regained")
        # Landing detection and auto-disarm.
        speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
        if self._armed:
            if self._in_air:
                landing = self._mode in (FlightMode.land, FlightMode.return_to_launch) or (
                    self._mode in STICK_MODES and self._stick_model.descending(self._live_sticks())
                )  # PX4's land detector: on the ground, not moving, and no climb asked for
                if pos[2] >= -0.02 and speed < 0.3 and landing:
                    self._in_air = False
                    self._touchdown_at = t
                    self._landed_state = mav.MAV_LANDED_STATE_ON_GROUND
                    self._statustext(mav.MAV_SEVERITY_INFO, "Landing detected")
                elif self._mode == FlightMode.land or (
                    self._mode == FlightMode.return_to_launch and self._rtl_phase == "descend"
                ):
                    self._landed_state = mav.MAV_LANDED_STATE_LANDING
                elif self._mode == FlightMode.takeoff:
                    self._landed_state = mav.MAV_LANDED_STATE_TAKEOFF
                else:
                    self._landed_state = mav.MAV_LANDED_STATE_IN_AIR
            elif pos[2] < -0.1:
                self._in_air = True
                self._landed_state = mav.MAV_LANDED_STATE_TAKEOFF
                # PX4 sets home when it detects the takeoff and corrects its altitude afterwards
                self._set_home_here()
                self._takeoff_at = t
                self._corrections_left = list(self._home_alt_corrections)
            if not self._in_air:
                since = self._touchdown_at if self._touchdown_at is not None else self._armed_at
                limit = self._p("COM_DISARM_LAND") if self._touchdown_at is not None else self._p("COM_DISARM_PRFLT")
                if self._mode != FlightMode.takeoff and limit > 0 and t - since >= limit:
                    self._disarm(
                        "Disarmed by auto-disarm on land" if self._touchdown_at is not None else "Disarmed: no takeoff"
                    )
        self._home_logic(t)
        # Mode progressions.
        if self._mode == FlightMode.takeoff and self._armed:
            tz = self._target[2]
            est = self._est_pos()
            if tz is not None and abs(est[2] - tz) < 0.15 and abs(vel[2]) < 0.3:
                self._set_mode(FlightMode.hold, "px4")
                self._target = [est[0], est[1], tz]
                self._statustext(mav.MAV_SEVERITY_INFO, "Takeoff complete, holding")
        elif self._mode == FlightMode.return_to_launch and self._armed and self._in_air:
            self._rtl_logic()
        elif self._mode == FlightMode.offboard and time.monotonic() - self._offboard_sp_wall > self._p("COM_OF_LOSS_T"):
            self._set_mode(FlightMode.hold, "failsafe")
            self._statustext(mav.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        # Failsafes.
        if self._armed and self._in_air:
            lost = not self._pos_ok and self._position_lost_at is not None and t - self._position_lost_at > 1.0
            if lost and self._mode not in (
                FlightMode.land,
                FlightMode.manual,
                FlightMode.altctl,
                FlightMode.stabilized,
            ):
                self._failsafe_action = self._failsafe_at = None
                self._set_mode(FlightMode.land, "failsafe")
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Failsafe activated")
            if self._battery < self._p("BAT_CRIT_THR") and self._battery_warned != "critical":
                self._battery_warned = "critical"
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Critical battery level, return now")
                if self._mode not in (FlightMode.return_to_launch, FlightMode.land):
                    # PX4 holds for COM_FAIL_ACT_T before the action (the pilot may take over)
                    self._failsafe(FlightMode.return_to_launch if self._pos_ok else FlightMode.land)
            if self._failsafe_at is not None and t >= self._failsafe_at and self._failsafe_action is not None:
                action, self._failsafe_action, self._failsafe_at = self._failsafe_action, None, None
                self._set_mode(action, "failsafe")
        if self._battery < self._p("BAT_LOW_THR") and not self._battery_warned:
            self._battery_warned = "low"
            self._statustext(mav.MAV_SEVERITY_WARNING, "Low battery level! Return advised")

    def _set_home_here(self) -> None:
        pos = self._est_pos()
        self._home_ned = [pos[0], pos[1], pos[2]]
        self.home_updates += 1
        self._pending_requests.add(mav.MAVLINK_MSG_ID_HOME_POSITION)

    def _home_logic(self, t: float) -> None:
        """PX4's home: altitude corrections for a while after takeoff (steps above 1 m), and a
        new home when the vehicle stands disarmed away from it (HomePosition.cpp)."""
        if self._takeoff_at is not None and self._corrections_left:
            after, offset = self._corrections_left[0]
            if t - self._takeoff_at > HOME_CORRECTION_WINDOW_S:
                self._corrections_left = []
            elif t - self._takeoff_at >= after:
                self._corrections_left.pop(0)
                if abs(offset) > HOME_CORRECTION_MIN_M:
                    self._home_ned[2] += offset  # home.z += offset, home.alt -= offset
                    self.home_updates += 1
                    self._pending_requests.add(mav.MAVLINK_MSG_ID_HOME_POSITION)
        if not self._armed and not self._in_air:
            pos, h = self.body.position, self._home_ned
            if math.hypot(pos[0] - h[0], pos[1] - h[1]) > 1.0 or abs(pos[2] - h[2]) > 1.5:
                self._set_home_here()

    def _rtl_logic(self) -> None:
        pos = self._est_pos()
        hx, hy, hz = self._home_ned
        dist = math.hypot(pos[0] - hx, pos[1] - hy)
        above_home = hz - pos[2]
        if self._rtl_phase == "climb":
            ret_alt = self._p("RTL_RETURN_ALT") if dist > self._p("RTL_MIN_DIST") else above_home
            self._rtl_alt = max(above_home, ret_alt)
            self._target = [pos[0], pos[1], hz - self._rtl_alt]
            self._target_yaw = self.body.yaw
            self._rtl_phase = "climbing"
        if self._rtl_phase == "climbing":
            if abs(above_home - self._rtl_alt) < 0.3:
                self._rtl_phase = "return"
                self._target = [hx, hy, hz - self._rtl_alt]
        elif (
            self._rtl_phase == "return"
            and dist < 0.3
            and math.hypot(self.body.velocity[0], self.body.velocity[1]) < 0.3
        ):
            self._rtl_phase = "descend"  # PX4 ≥ 1.14 reports RETURN_TO_LAUNCH until landed
            self._target = [hx, hy, None]

    def _setpoint(self, dt: float = MAX_STEP_S) -> Setpoint | None:
        """What the position controller tracks, on the truth: PX4 holds its *estimate* on the
        setpoint, so the setpoint moves by minus the estimate's error."""
        sp = self._setpoint_estimate(dt)
        e = self.positioning.error_m
        if sp is None or not any(e):
            return sp
        x, y, z = sp.position
        sp.position = (
            None if x is None else x - e[0],
            None if y is None else y - e[1],
            None if z is None else z - e[2],
        )
        return sp

    def _setpoint_estimate(self, dt: float = MAX_STEP_S) -> Setpoint | None:
        if not self._armed:
            return None
        pos = self.body.position
        if self._mode in STICK_MODES:  # the pilot's sticks fly it (from the ground too)
            return self._stick_model.setpoint(
                self._mode, self._live_sticks(), pos, self.body.velocity, self.body.yaw, dt
            )
        if not self._in_air and self._mode not in (FlightMode.takeoff, FlightMode.offboard):
            return Setpoint((pos[0], pos[1], 0.0), v_down_max=0.5)
        if self._mode == FlightMode.takeoff:
            tko = self._p("MPC_TKO_SPEED")
            return Setpoint(tuple(self._target), yaw=self._target_yaw, v_up_max=tko)  # type: ignore[arg-type]
        if self._mode == FlightMode.land or (
            self._mode == FlightMode.return_to_launch and self._rtl_phase == "descend"
        ):
            alt = -pos[2]
            v_down = self._p("MPC_LAND_SPEED") if alt < self._p("MPC_LAND_ALT1") else self._p("MPC_Z_VEL_MAX_DN")
            return Setpoint((self._target[0], self._target[1], None), velocity=(0.0, 0.0, v_down), yaw=self._target_yaw)
        if self._mode == FlightMode.offboard and self._offboard_sp is not None:
            n, e, d, yaw = self._offboard_sp
            return Setpoint((n, e, d), yaw=yaw)
        cruise = self._p("MPC_XY_CRUISE")
        return Setpoint(tuple(self._target), yaw=self._target_yaw, v_xy_max=cruise)  # type: ignore[arg-type]

    def _arm(self) -> tuple[int, str | None]:
        if self._armed:
            return mav.MAV_RESULT_ACCEPTED, None
        reason = None
        if self._deny_arm:
            reason = "Arming denied: preflight check failed (injected)"
        elif not self._gps_ok and self._p("COM_ARM_WO_GPS") == 0:
            reason = "Arming denied: GPS fix too low"
        elif self._battery < self._p("BAT_LOW_THR"):
            reason = "Arming denied: low battery"
        elif self._p("NAV_DLL_ACT") > 0 and self._gcs_lost:  # rcAndDataLinkCheck.cpp
            reason = "Preflight Fail: No connection to the GCS"
        if reason:
            self._statustext(mav.MAV_SEVERITY_CRITICAL, reason)
            return mav.MAV_RESULT_DENIED, reason
        if not self._gps_ok and self._p("COM_ARM_WO_GPS") == 1:
            # PX4's default: arming without GNSS is allowed, with a warning (COM_ARM_WO_GPS = 1)
            self._statustext(mav.MAV_SEVERITY_WARNING, "Preflight: GPS fix too low")
        self._armed = True
        self._armed_at = self.sim_time_s
        self._touchdown_at = None
        self._set_home_here()  # PX4 sets home at arming (Commander::arm)
        self.body.reset_controller()
        self._stick_model.reset()
        self._statustext(mav.MAV_SEVERITY_INFO, "Armed by external command")
        return mav.MAV_RESULT_ACCEPTED, None

    def _disarm(self, text: str = "Disarmed by external command") -> None:
        self._armed = False
        self._in_air = False
        self._touchdown_at = None
        self._landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self._failsafe_action = self._failsafe_at = None
        self._statustext(mav.MAV_SEVERITY_INFO, text)
        # PX4 goes back to the last mode the user chose that allows arming (LAND, RTL and
        # TAKEOFF do not): UserModeIntention::onDisarm
        if self._mode != self._after_disarm or self._intended != self._after_disarm:
            self._set_mode(self._after_disarm, "px4")

    def _statustext(self, severity: int, text: str) -> None:
        self._status_texts.append((severity, text[:50]))

    # ------------------------------------------------------------------ MAVLink in

    def _handle(self, link: UdpLink, m: mav.MAVLink_message) -> None:
        t = m.get_type()
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if m.target_system not in (0, self.system_id) or m.target_component not in (0, 1):
                return
            with self._lock:
                self._handle_command(link, m, t == "COMMAND_INT")
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if m.target_system not in (0, self.system_id):
                return
            with self._lock:
                self._offboard_setpoint(m)
        elif t in ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"):
            if m.target_system not in (0, self.system_id):
                return
            with self._lock:
                self._handle_param(link, m)
        elif t in ("ODOMETRY", "VISION_POSITION_ESTIMATE", "ATT_POS_MOCAP"):
            with self._lock:
                self._external_vision(m, t)
        elif t == "SET_GPS_GLOBAL_ORIGIN":
            if m.target_system != self.system_id:
                return
            with self._lock:
                # EKF2's origin (mavlink_receiver → VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN → setEkfGlobalOrigin):
                # the fixed local frame gets this global anchor
                self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
                self.positioning.set_origin()
                self._pending_requests.add(mav.MAVLINK_MSG_ID_HOME_POSITION)
        elif t == "MANUAL_CONTROL":
            if m.target not in (0, self.system_id):
                return
            self.pilot_sticks(Sticks.from_manual_control(m.x, m.y, m.z, m.r))
        elif t == "HEARTBEAT":
            with self._lock:
                # PX4 (mavlink_receiver.cpp): a GCS from any system counts for the data-link-loss
                # failsafe, an onboard controller only from the vehicle's own system
                if m.type == mav.MAV_TYPE_GCS:
                    self._gcs_heartbeat_wall = time.monotonic()
                    self._gcs_heartbeat_on[id(link)] = self._gcs_heartbeat_wall
                elif m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER and m.get_srcSystem() == self.system_id:
                    self._obc_heartbeat_wall = time.monotonic()

    def _external_vision(self, m: Any, kind: str) -> None:
        """EV as PX4's mavlink_receiver and EKF2 take it (:mod:`.positioning`)."""
        wall = time.monotonic()
        if kind == "ODOMETRY":
            self.positioning.odometry(
                wall, m.frame_id, m.estimator_type, (m.x, m.y, m.z), list(m.pose_covariance), m.reset_counter,
                m.quality,
            )  # fmt: skip
        elif kind == "VISION_POSITION_ESTIMATE":
            self.positioning.vision_position_estimate(wall, (m.x, m.y, m.z), list(m.covariance), m.reset_counter)
        else:
            self.positioning.mocap_message()

    def _reboot(self) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 1: PX4 refuses while armed; otherwise it
        goes silent for a moment and comes back with the reboot-only parameters applied."""
        if self._armed:
            self._statustext(mav.MAV_SEVERITY_CRITICAL, "Reboot denied: disarm first")
            return mav.MAV_RESULT_DENIED
        self._reboots += 1
        self._reboot_at = time.monotonic() + 0.05  # the ack goes out before the silence
        return mav.MAV_RESULT_ACCEPTED

    def _finish_reboot(self) -> None:
        self._link_down_until = time.monotonic() + REBOOT_SILENCE_S
        self.positioning.boot()
        self.positioning.origin_set = self.positioning.gps_pos_enabled and self._gps_ok
        self._t_boot_wall = time.monotonic() + REBOOT_SILENCE_S
        self._set_mode(FlightMode.hold, "px4")

    def _handle_command(self, link: UdpLink, m: Any, is_int: bool) -> None:
        cmd = m.command
        result: int | None
        if is_int:
            # latitude/longitude in degrees, as PX4's receiver converts them
            params = (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z)
            if m.x == 0x7FF80000 and m.y == 0x7FF80000:  # a NaN sent as an integer
                result = mav.MAV_RESULT_DENIED
            elif m.frame != mav.MAV_FRAME_GLOBAL_INT:
                # PX4 main (mavlink_receiver.cpp): "frame invalid for command", for every command
                result = MAV_RESULT_UNSUPPORTED_MAV_FRAME
            else:
                result = None
        else:
            params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            result = None
        self._cmd_src_component = m.get_srcComponent()
        if result is None:
            result = self._execute(cmd, params, m.get_srcSystem(), link)
        self.received_commands.append(ReceivedCommand(time.monotonic(), cmd, params, result))
        if result is None:
            return
        if self._drop_acks is None or cmd in self._drop_acks:
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            # PX4 main answers DO_SET_MODE twice: mavlink_receiver at once with ACCEPTED, then
            # commander with its own result (TEMPORARILY_REJECTED when the mode cannot run).
            self._queue_ack(mav.MAVLink_command_ack_message(cmd, mav.MAV_RESULT_ACCEPTED, 0, 0, *src))
            self._second_acks.append(
                (
                    time.monotonic() + self.COMMANDER_ACK_DELAY_S,
                    mav.MAVLink_command_ack_message(cmd, result, 0, 0, *src),
                )
            )
            return
        self._queue_ack(mav.MAVLink_command_ack_message(cmd, result, 0, 0, *src))

    COMMANDER_ACK_DELAY_S = 0.03
    """Wall seconds between mavlink_receiver's ack of DO_SET_MODE and commander's."""

    def _queue_ack(self, ack: mav.MAVLink_message) -> None:
        if self._ack_delay_s > 0:
            self._delayed.append((time.monotonic() + self._ack_delay_s, ack))
        else:
            self._send_all(ack)

    def _execute(self, cmd: int, p: tuple[float, ...], src: int, link: UdpLink) -> int | None:
        A, D = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                return self._arm()[0]
            if not self._armed:
                return A
            if self._in_air and _int(p[1]) != 21196:
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                return D
            self._disarm()
            return A
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if not self._armed:
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarm")
                return D
            if self._mode == FlightMode.takeoff or self._in_air:
                return A  # a retry, or already flying (PX4 accepts and keeps flying)
            if not self._pos_ok:
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Takeoff denied: no position")
                return D
            pos = self._est_pos()
            # param7 AMSL through the fixed origin of the local frame, else MIS_TAKEOFF_ALT above home
            tz = -(p[6] - self.home[2]) if math.isfinite(p[6]) else self._home_ned[2] - self._p("MIS_TAKEOFF_ALT")
            self._set_mode(FlightMode.takeoff, "user")
            self._target = [pos[0], pos[1], min(tz, pos[2] - 0.5)]
            self._target_yaw = self.body.yaw if not math.isfinite(p[3]) else p[3]
            self._statustext(mav.MAV_SEVERITY_INFO, "Takeoff detected")
            return A
        if cmd == mav.MAV_CMD_NAV_LAND:
            if not self._armed:
                return D
            if self._mode != FlightMode.land:
                self._set_mode(FlightMode.land, "user")
            return A
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not _int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return D
            mode = decode_set_mode(_int(p[1]), _int(p[2]))
            return self._request_mode(mode)
        if cmd == mav.MAV_CMD_DO_REPOSITION:
            # PX4 main's commander: param2 must ask for the mode change (bit 0) and nothing else
            flags = _int(p[1])
            if not flags & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or flags & ~mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return mav.MAV_RESULT_UNSUPPORTED
            if not (self._armed and self._in_air):
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Reposition denied: not flying")
                return D
            if not self._pos_ok or not self.positioning.origin_set:
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            lat, lon, alt = p[4], p[5], p[6]  # degrees, AMSL
            n, e, d = global_to_ned(*self.home, lat, lon, alt)  # through the fixed origin
            self._set_mode(FlightMode.hold, "user")
            self._target = [n, e, min(d, -0.5)]
            if math.isfinite(p[3]):
                self._target_yaw = p[3]
            return A
        if cmd == MAV_CMD_ACTUATOR_TEST:
            return self._actuator_test(p)
        if cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return self._reboot() if _int(p[0]) == 1 else mav.MAV_RESULT_UNSUPPORTED
        # MAV_CMD_DO_MOTOR_TEST (209) was removed from PX4 in 2022: UNSUPPORTED like any unknown command
        if cmd == mav.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                self.params["MPC_XY_CRUISE"] = (float(p[1]), mav.MAV_PARAM_TYPE_REAL32)
            return A
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = _int(p[0])
            if msg_id in _ON_REQUEST or msg_id in DEFAULT_RATES_HZ:
                self._pending_requests.add(msg_id)
                return A
            return mav.MAV_RESULT_UNSUPPORTED
        if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._pending_requests.add(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return A
        if cmd == mav.MAV_CMD_GET_HOME_POSITION:
            self._pending_requests.add(mav.MAVLINK_MSG_ID_HOME_POSITION)
            return A
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = _int(p[0]), (p[1] if math.isfinite(p[1]) else 0.0)
            if msg_id not in DEFAULT_RATES_HZ:
                return mav.MAV_RESULT_UNSUPPORTED
            if interval_us < 0:
                self._intervals[msg_id] = math.inf
            elif interval_us == 0:
                rate = DEFAULT_RATES_HZ[msg_id] * max(1.0, self._stream_rate_scale)
                self._intervals[msg_id] = 1.0 / min(50.0, rate) if rate > 0 else math.inf
            else:
                self._intervals[msg_id] = max(interval_us * 1e-6 / self._stream_rate_scale, 0.005)
            self._next_send.pop(msg_id, None)
            return A
        return mav.MAV_RESULT_UNSUPPORTED

    def _actuator_test(self, p: tuple[float, ...]) -> int:
        """MAV_CMD_ACTUATOR_TEST as PX4's Commander::handleCommandActuatorTest: disarmed and
        COM_MOT_TEST_EN = 1 only (DENIED, no text); param5 the output function (1..12 motors,
        33..40 servos, or 1000 + PX4's own function number), param1 the value (0..1 for a
        motor, NaN stops it), param2 the timeout in s (0 or less ends the test; at most 3 s)."""
        if self._armed or self._p("COM_MOT_TEST_EN") != 1:
            return mav.MAV_RESULT_DENIED
        function = _int(round(p[4])) if math.isfinite(p[4]) else 0
        if function < 1000:
            if 1 <= function <= 12:
                motor: int | None = function
            elif 33 <= function < 33 + 8:
                motor = None  # a servo: accepted, not simulated
            else:
                return mav.MAV_RESULT_UNSUPPORTED
        else:
            f = function - 1000
            motor = f - 100 if 101 <= f <= 112 else None
        timeout_ms = round(p[1] * 1000.0) if math.isfinite(p[1]) else 0
        if motor is not None:
            if timeout_ms <= 0:
                self._motor_test.pop(motor, None)  # ACTION_RELEASE_CONTROL
            else:
                value = p[0] if math.isfinite(p[0]) else 0.0
                timeout_s = min(timeout_ms, 1000.0 * ACTUATOR_TEST_MAX_S) / 1000.0
                self._motor_test[motor] = (max(0.0, min(1.0, value)), self.sim_time_s + timeout_s)
        return mav.MAV_RESULT_ACCEPTED

    def _request_mode(self, mode: FlightMode) -> int:
        A, D = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
        if mode == FlightMode.unknown or mode in (FlightMode.mission, FlightMode.ready, FlightMode.follow_me):
            return D
        if mode == self._mode:
            return A
        if mode == FlightMode.takeoff:
            return D  # PX4 takes off with NAV_TAKEOFF, not by mode
        cannot_run = (
            mode == FlightMode.offboard and time.monotonic() - self._offboard_sp_wall > self._p("COM_OF_LOSS_T")
        ) or (mode in (FlightMode.hold, FlightMode.return_to_launch, FlightMode.posctl) and not self._pos_ok)
        if cannot_run and self._armed:  # PX4 allows any mode change while disarmed
            if self._cmd_src_component == COMP_ID_MISSIONPLANNER:  # Commander::printRejectMode
                name = PX4_MODE_NAMES.get(mode, mode.value)
                self._statustext(mav.MAV_SEVERITY_CRITICAL, f"Switching to {name} is currently not available")
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._set_mode(mode, "user")
        return A

    def _offboard_setpoint(self, m: Any) -> None:
        mask = m.type_mask
        pos_ignored = mask & 0b111 == 0b111
        if pos_ignored:
            return  # only position setpoints are simulated
        yaw = None if mask & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(m.yaw)
        self._offboard_sp = (float(m.x), float(m.y), float(m.z), yaw)
        self._offboard_sp_wall = time.monotonic()

    def _handle_param(self, link: UdpLink, m: Any) -> None:
        t = m.get_type()
        names = list(self.params)
        if t == "PARAM_REQUEST_LIST":
            for i, name in enumerate(names):
                self._send_param(link, name, i)
            return
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        if t == "PARAM_REQUEST_READ":
            if m.param_index >= 0 and not name:
                if m.param_index < len(names):
                    self._send_param(link, names[m.param_index], m.param_index)
                return
            if name in self.params:
                self._send_param(link, name, names.index(name))
            return
        # PARAM_SET: unknown names are ignored (PX4 sends nothing back, the client times out).
        if name not in self.params:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"param {name} unknown")
            return
        ptype = self.params[name][1]
        value = float(m.param_value)
        if ptype != mav.MAV_PARAM_TYPE_REAL32:
            if m.param_type not in (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_REAL64):
                # an integer sent bytewise in the float field (MAVSDK, QGC: PX4's PARAM_ENCODE_BYTEWISE)
                import struct

                value = float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
            value = float(round(value))
        self.params[name] = (value, ptype)
        self._send_param(None, name, names.index(name))

    def _send_param(self, link: UdpLink | None, name: str, index: int) -> None:
        value, ptype = self.params[name]
        msg = mav.MAVLink_param_value_message(name.encode(), value, ptype, len(self.params), index)
        if ptype != mav.MAV_PARAM_TYPE_REAL32:
            # PX4 sends integers bytewise in the float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
            import struct

            msg.param_value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        if link is None:
            self._send_all(msg)
        else:
            self._send_link(link, msg)

    # ------------------------------------------------------------------ MAVLink out

    def _send_all(self, msg: mav.MAVLink_message) -> None:
        for link in self._links:
            self._send_link(link, msg)

    def _send_link(self, link: UdpLink, msg: mav.MAVLink_message) -> None:
        if time.monotonic() < self._link_down_until:
            return
        with contextlib.suppress(Exception):
            link.send(msg)

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._t_boot_wall) * 1000) & 0xFFFFFFFF

    def _link_checks(self, now: float) -> None:
        """PX4's data link checks (Commander.cpp), on the wall clock as the sim's other link
        timers: the GCS is lost COM_DL_LOSS_T after its last heartbeat (only once one was seen)
        and then NAV_DLL_ACT acts in the air (1 hold, 2 return, 3 land, after COM_FAIL_ACT_T);
        the onboard controller's loss after COM_OBC_LOSS_T is only reported."""
        if self._gcs_heartbeat_wall is not None:
            lost = now - self._gcs_heartbeat_wall > self._p("COM_DL_LOSS_T")
            if lost and not self._gcs_lost:
                self._gcs_lost = True
                self._statustext(mav.MAV_SEVERITY_INFO, "Connection to ground station lost")
                action = {1: FlightMode.hold, 2: FlightMode.return_to_launch, 3: FlightMode.land}.get(
                    _int(self._p("NAV_DLL_ACT"))
                )
                if action is not None and self._armed and self._in_air:
                    self._failsafe(action)
            elif not lost and self._gcs_lost:
                self._gcs_lost = False
                self._statustext(mav.MAV_SEVERITY_INFO, "GCS connection regained")
        if self._obc_heartbeat_wall is not None:
            lost = now - self._obc_heartbeat_wall > self._p("COM_OBC_LOSS_T")
            if lost and not self._obc_lost:
                self._obc_lost = True
                self._statustext(mav.MAV_SEVERITY_CRITICAL, "Connection to mission computer lost")
            elif not lost and self._obc_lost:
                self._obc_lost = False
                self._statustext(mav.MAV_SEVERITY_INFO, "Onboard controller regained")

    def _failsafe(self, action: FlightMode) -> None:
        """PX4's failsafe: Hold for COM_FAIL_ACT_T, then ``action`` (the user's intention stays)."""
        if self._mode == action:
            return
        delay = self._p("COM_FAIL_ACT_T")
        if delay > 0.1 and action != FlightMode.hold:
            self._failsafe_action, self._failsafe_at = action, self.sim_time_s + delay
            self._set_mode(FlightMode.hold, "failsafe")
            self._statustext(mav.MAV_SEVERITY_CRITICAL, f"Failsafe activated: entering Hold for {round(delay)} seconds")
        else:
            self._set_mode(action, "failsafe")
            self._statustext(mav.MAV_SEVERITY_CRITICAL, "Failsafe activated")

    def _send_due(self, now: float) -> None:
        if self._delayed:
            due = [a for a in self._delayed if a[0] <= now]
            self._delayed = [a for a in self._delayed if a[0] > now]
            for _, ack in due:
                self._send_all(ack)
        if self._second_acks:
            due = [a for a in self._second_acks if a[0] <= now]
            self._second_acks = [a for a in self._second_acks if a[0] > now]
            for _, ack in due:
                self._queue_ack(ack)
        if self._reboot_at is not None and now >= self._reboot_at:
            self._reboot_at = None
            self._finish_reboot()
        if now < self._link_down_until:
            self._status_texts.clear()
            return
        # PX4 sends HEARTBEAT at 1 Hz of its time, and nothing in between: a mode or arming
        # change shows in the next one (unless heartbeat_on_change)
        key = (self._mode, self._armed) if self._heartbeat_on_change else self._hb_key
        if now >= self._next_heartbeat or key != self._hb_key:
            self._next_heartbeat = now + self._heartbeat_period_s
            self._hb_key = key
            self._send_all(self._heartbeat())
        # PX4 sends STATUSTEXT on a link only while it hears a ground station's heartbeats there
        # (streams/STATUSTEXT.hpp: is_gcs_connected(), telemetry_status.heartbeat_type_gcs,
        # HEARTBEAT_TIMEOUT_US 2.5 s): a companion computer's link (ours) gets none
        wall = time.monotonic()
        gcs_links = [
            lk for lk in self._links if wall - self._gcs_heartbeat_on.get(id(lk), -math.inf) <= GCS_HEARTBEAT_TIMEOUT_S
        ]
        for sev, text in self._status_texts:
            for lk in gcs_links:
                self._send_link(lk, mav.MAVLink_statustext_message(sev, text.encode()))
        self._status_texts.clear()
        for msg_id in list(self._pending_requests):
            msg = self._build(msg_id)
            if msg is not None:
                self._send_all(msg)
        self._pending_requests.clear()
        for msg_id, interval in self._intervals.items():
            if not math.isfinite(interval):
                continue
            nxt = self._next_send.get(msg_id, 0.0)
            if now >= nxt:
                self._next_send[msg_id] = now + interval if now - nxt > interval else nxt + interval
                msg = self._build(msg_id)
                if msg is not None:
                    self._send_all(msg)

    def _heartbeat(self) -> mav.MAVLink_message:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self._armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if self._mode not in (FlightMode.manual, FlightMode.acro, FlightMode.stabilized):
            base |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self._mode in (FlightMode.posctl, FlightMode.offboard) or self._mode.value in (
            "HOLD",
            "TAKEOFF",
            "LAND",
            "RETURN_TO_LAUNCH",
        ):
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if (encode_custom_mode(self._mode) >> 16) & 0xFF == MAIN_AUTO:
            base |= mav.MAV_MODE_FLAG_AUTO_ENABLED
        state = mav.MAV_STATE_ACTIVE if self._armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, encode_custom_mode(self._mode), state, 3
        )

    def _build(self, msg_id: int) -> mav.MAVLink_message | None:
        p, v = self._est_pos(), self.body.velocity
        has_global = self._pos_ok and self.positioning.origin_set
        if msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            health = _SENSORS
            if not self._gps_ok:
                health &= ~mav.MAV_SYS_STATUS_SENSOR_GPS
            if not self._pos_ok:
                health &= ~mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            if self._deny_arm or not self._pos_ok or self._battery < self._p("BAT_LOW_THR"):
                health &= ~mav.MAV_SYS_STATUS_PREARM_CHECK
            if self._battery < self._p("BAT_LOW_THR"):
                health &= ~mav.MAV_SYS_STATUS_SENSOR_BATTERY
            mv = int(self._voltage() * 1000)
            return mav.MAVLink_sys_status_message(
                _SENSORS,
                _SENSORS,
                health,
                300,
                mv,
                1200 if self._armed else 50,
                round(self._battery * 100),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not has_global:
                return None
            lat, lon, alt = ned_to_global(*self.home, p[0], p[1], p[2])
            hdg = int(math.degrees(self.body.yaw) % 360 * 100)
            return mav.MAVLink_global_position_int_message(
                self._boot_ms(),
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000),
                round((self._home_ned[2] - p[2]) * 1000),  # above PX4's current home
                round(v[0] * 100),
                round(v[1] * 100),
                round(v[2] * 100),
                hdg,
            )
        if msg_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not self._pos_ok:
                return None
            return mav.MAVLink_local_position_ned_message(self._boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2])
        if msg_id == mav.MAVLINK_MSG_ID_ATTITUDE:
            r, pi, y = self.body.attitude()
            return mav.MAVLink_attitude_message(self._boot_ms(), r, pi, y, 0.0, 0.0, 0.0)
        if msg_id == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = euler_to_quaternion(*self.body.attitude())
            return mav.MAVLink_attitude_quaternion_message(self._boot_ms(), q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0)
        if msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, self._landed_state)
        if msg_id == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
            mv = int(self._voltage() * 1000)
            cells = [mv // 4] * 4 + [65535] * 6
            return mav.MAVLink_battery_status_message(
                0,
                mav.MAV_BATTERY_FUNCTION_ALL,
                mav.MAV_BATTERY_TYPE_LIPO,
                2500,
                cells,
                1200 if self._armed else 50,
                int((1.0 - self._battery) * 5000),
                -1,
                round(self._battery * 100),
            )
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = ned_to_global(*self.home, p[0], p[1], p[2])
            fix = mav.GPS_FIX_TYPE_3D_FIX if self._gps_ok else mav.GPS_FIX_TYPE_NO_FIX
            sats = 12 if self._gps_ok else 0
            if not self._gps_ok:
                lat = lon = 0.0
            return mav.MAVLink_gps_raw_int_message(
                int(time.monotonic() * 1e6), fix, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 70, 90, 0, 0, sats
            )
        if msg_id == MAVLINK_MSG_ID_CURRENT_MODE:
            return MAVLink_current_mode_message(
                _STANDARD_MODE.get(self._mode, 0), encode_custom_mode(self._mode), encode_custom_mode(self._intended)
            )
        if msg_id == mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            ep = 0.01 if self.positioning.ev_active else (0.3 if self._pos_ok else 99.0)
            return mav.MAVLink_estimator_status_message(
                int(time.monotonic() * 1e6), self.positioning.estimator_flags(), 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, ep, 0.05,
            )  # fmt: skip
        if msg_id == mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            # SIH's ground truth (HIL_STATE_QUATERNION.hpp: the *_groundtruth topics): the truth,
            # not the estimate, in the fixed origin's global coordinates
            tp = self.body.position
            lat, lon, alt = ned_to_global(*self.home, tp[0], tp[1], tp[2])
            q = euler_to_quaternion(*self.body.attitude())
            return mav.MAVLink_hil_state_quaternion_message(
                int((time.monotonic() - self._t_boot_wall) * 1e6), list(q), 0.0, 0.0, 0.0,
                round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                round(v[0] * 100), round(v[1] * 100), round(v[2] * 100), 0, 0, 0, 0, 0,
            )  # fmt: skip
        if msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
            if not self.positioning.origin_set:
                return None
            h = self._home_ned
            lat, lon, alt = ned_to_global(*self.home, h[0], h[1], h[2])
            return mav.MAVLink_home_position_message(
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000),
                h[0],
                h[1],
                h[2],
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            )
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
            return mav.MAVLink_autopilot_version_message(
                caps,
                version,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0x26AC,
                0x0011,
                0x5449_4C54_5853_494D + self.system_id,
            )
        return None

    def _voltage(self) -> float:
        return 4 * (3.5 + 0.7 * self._battery)  # 4S LiPo, 14.0 V empty .. 16.8 V full
